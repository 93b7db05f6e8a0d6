# heldout_classes at MMAUD's own resolution (two 1280 x 960 Mei fisheyes, lens_scale 1.0): the drone spans 5-20 px
# as in the real data instead of the quick rig's 2, enough for the crops to show its shape (docs/accuracy.md,
# "Classification": the crop classifier). 80 x 6 s flights write about 21 GB of PNGs (the sensor noise does not
# compress); `prinet simulate --scenario heldout_classes_full --out DIR --seed 43`, then `prinet preprocess`.
name: heldout_classes_full
description: heldout_classes at full resolution (MMAUD's 1280 x 960 fisheyes), four drone types, 80 short flights
sequences: 80
duration_s: 6.0
rig:
  lens_scale: 1.0
image:
  noise_bank_frames: 2
clocks:
  camera_hz: 10.0
  label_hz: 5.0
trajectory:
  range_m: [5.0, 40.0]
scene:
  n_trees: [6, 14]
  tree_distance_m: [8.0, 35.0]
