# One continuous tube: no inter-stage steps, so no step contact is built.
plant:
  ros__parameters:
    step_count: 0
    travel: 0.06
    duration: 12.0
    thrust_times: [0.05, 0.25]
    thrust_values: [0.0, 60.0]
