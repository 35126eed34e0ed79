# A small sweep: the prototype scene at 250 Hz under two loads and three seeded draws of the plant's
# friction (down to half the model's, where it slips), each with two sensor-noise seeds: 12 cases of
# a few seconds each. `tdrive sweep example` runs it; `tdrive sweep report out/sweeps/example.parquet`
# plots it.
scene: prototype            # a shipped scene name, or a scene file (relative to this file)
fixed:                      # overrides of every case (any `tdrive sim --set` name)
  rate: 250
grid:                       # every combination of these values
  load: [50, 80]
random:                     # seeded uniform draws within the ranges, each with every grid point
  draws: 3
  seed: 1
  ranges:
    friction_scale: [0.5, 1.2]
replicates: 2               # sensors.seed: the scene's, then +1
