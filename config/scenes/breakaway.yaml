# The paper's stage 3 by design: open loop, the preload held low (14 N of thrust, about 8.5 N at the
# wheel) while the drive's torque rises, so the contact breaks away and slides; at 4 s the thrust rises
# to 60 N, the wheel grips and rolls off. One continuous tube: the regimes are the static, sliding
# and rolling ones, with no step to mix them with.
plant:
  ros__parameters:
    control: open-loop
    step_count: 0
    drive_start: 2.5
    duration: 9.0
    travel: 0.025
    thrust_times: [0.05, 0.25, 4.0, 4.6]
    thrust_values: [0.0, 14.0, 14.0, 60.0]
