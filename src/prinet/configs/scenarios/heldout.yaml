# A held-out scenario for the every-instant measurement (docs/accuracy.md, "Every instant"): other drones (the
# extra Mavic 2 and Avata beside Phantom 4 and M300), more and nearer trees, 48 x 10 s flights, cameras 10 Hz,
# labels 5 Hz as in the demo. `prinet simulate --scenario heldout --out heldout --seed 7`.
name: heldout
description: held-out quick variant, other drones and trees
sequences: 48
duration_s: 10.0
drones: [mavic2, avata, phantom4, m300]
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
