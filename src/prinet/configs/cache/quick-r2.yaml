# The quick profile's cache before R = 64 (prinet.profiles.PROFILES["quick"].cache with a splat radius of 2 px),
# the cache of docs/accuracy.md's earlier tables. Use: prinet preprocess --config configs/cache/quick-r2.yaml
detector:
  kind: truth
  onnx:
    classes: null
    conf_threshold: 0.25
    input_size: 640
    iou_threshold: 0.45
    max_det: 300
    num_threads: 0
    pad_value: 114
    stride: 32
  path: null
  truth:
    class_id: 0
    jitter: 0.05
    min_box_px: 0.5
    miss_prob: 0.0
    score: 1.0
    seed: 0
pairing:
  gate_ms: 50.0
  reference: null
  required:
  - Image
  - livox_avia
sample:
  depth_hw:
  - 64
  - 64
  depth_view: roi
  geo:
    channels:
    - depth
    - u
    - v
    - hit
    - sparse_depth
    max_depth_m: 100.0
    radius: 2
  lidars:
  - livox_avia
  max_points: 256
  require_points: false
  roi:
    context: 2.0
    crop_hw:
    - 64
    - 64
    min_size_px: 16.0
    square: true
shard_size: 128
