# Small, fast flights for CPU experiments and tests: MMAUD's lenses at 1/4 resolution (320 x 240 per view),
# drones 5-40 m away. Every other setting is the simulator's default (see docs/data.md for the keys).
name: quick
description: MMAUD-like rig at quarter resolution, 8 x 30 s flights, 5-40 m
sequences: 8
duration_s: 30.0
rig:
  lens_scale: 0.25
image:
  noise_bank_frames: 4      # reuse slices of a noise bank (faster than fresh noise per frame)
trajectory:
  range_m: [5.0, 40.0]
