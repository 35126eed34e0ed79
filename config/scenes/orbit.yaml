# In orbit: the whole device (six components share the 100 N constant load on the fourth stage tube),
# no gravity (the F_gz term is absent). Device facts every node reads: the /** section.
/**:
  ros__parameters:
    gravity: 0.0
    load: 100.0
plant:
  ros__parameters:
    duration: 26.0
    thrust_times: [0.05, 0.25]
    thrust_values: [0.0, 85.0]
