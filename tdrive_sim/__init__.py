"""tdrive_sim: the lab around the device - the simulated plant, scenes, recorder, reports, benchmarks
and the `tdrive` tool. It may import tdrive_control; tdrive_control never imports it."""
