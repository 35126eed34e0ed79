# The stiff case: rubber 100 times stiffer and a relaxation time 100 times shorter than the prototype's.
# The contact's modes then run at thousands of radians per second while the motion takes seconds.
plant:
  ros__parameters:
    contact_modulus: 86640000.0
    relaxation_time: 0.0005
    duration: 26.0
    thrust_times: [0.05, 0.25]
    thrust_values: [0.0, 85.0]
