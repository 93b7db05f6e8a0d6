"""PRI-Net: lightweight multimodal (stereo fisheye camera + LiDAR) 3D UAV localization.

Subpackages: ``geometry`` (poses, Mei/pinhole cameras, LiDAR scan patterns), ``data`` (MMAUD reader,
pairing, splits, simulator), ``preprocess`` (rectification, detection, ROI, 3DPCS splatting, cache),
``models``, ``train``, ``deploy`` and ``experiments``.
"""

__version__ = "0.1.0"
