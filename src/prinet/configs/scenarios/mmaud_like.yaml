# The MMAUD rig at full resolution: two 1280 x 960 Mei fisheyes (MMAUD's Kalibr intrinsics) 0.178 m apart,
# looking up; Livox Avia looking up; Mid-360 upright; radar. Camera ~30 Hz, LiDAR 10 Hz, labels ~20 Hz.
# Drones: MMAUD's four classes, 5-60 m from the station. Extrinsics are nominal (none are published).
name: mmaud_like
description: MMAUD rig at full resolution, 20 x 60 s flights, 5-60 m, four drone types
sequences: 20
duration_s: 60.0
drones: [mavic3, m30, m300, phantom4]
label_1x3_fraction: 0.02    # the release stores a few labels as (1, 3)
image:
  noise_bank_frames: 2      # slices of a 2-frame noise bank: fresh per-pixel noise costs ~0.1 s per 1280x960 view
rig:
  lens_scale: 1.0
  baseline_m: 0.178
  centre_m: [0.0, 0.2, -0.1]
  rotvec_rad: [0.0, 0.0, 0.0]
  rectified_fov_deg: 120.0
trajectory:
  range_m: [5.0, 60.0]
  max_zenith_deg: 40.0
  speed_mps: [1.0, 8.0]
