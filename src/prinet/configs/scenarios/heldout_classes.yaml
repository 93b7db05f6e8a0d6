# A held-out scenario for drone classification (issue 22, docs/accuracy.md "Classification"): MMAUD's four types
# (Mavic 3, M30, M300, Phantom 4, the simulator's default), more and nearer trees than the demo's, and many short
# flights so that the flight-level decision is measured over more than a handful of test flights: 80 x 6 s,
# cameras 10 Hz, labels 5 Hz as in the demo. `prinet simulate --scenario heldout_classes --out DIR --seed 11`.
name: heldout_classes
description: held-out quick variant for classification, MMAUD's four drone types, 80 short flights
sequences: 80
duration_s: 6.0
rig:
  lens_scale: 0.25
image:
  noise_bank_frames: 4
clocks:
  camera_hz: 10.0
  label_hz: 5.0
trajectory:
  range_m: [5.0, 40.0]
scene:
  n_trees: [6, 14]
  tree_distance_m: [8.0, 35.0]
