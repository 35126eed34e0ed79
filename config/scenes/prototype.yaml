# The paper's test prototype: one drive component on the ground (gravity along the mast), 60 N load
# shared by six wheels, through the local sleeve's three 4 mm steps at Table 1's speed. Its device
# facts are every node's defaults; everything not stated is a default (tdrive sim --list-parameters).
plant:
  ros__parameters:
    duration: 26.0
    # open-loop thrust, used when no preload controller runs: enough for the steps, short of a jam
    thrust_times: [0.05, 0.25]
    thrust_values: [0.0, 85.0]
