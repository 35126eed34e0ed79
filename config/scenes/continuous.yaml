# One continuous tube: no inter-stage steps, so no step contact is built; 60 mm of travel in 14 s.
plant:
  ros__parameters:
    step_count: 0
    travel: 0.06
    duration: 14.0
    thrust_times: [0.05, 0.25]
    thrust_values: [0.0, 60.0]
