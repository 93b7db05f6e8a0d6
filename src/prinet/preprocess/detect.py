"""The frozen UAV detector of PRI-Net's preprocessing (paper section IV-A): image -> scored boxes.

Two implementations behind the :class:`Detector` protocol:

- :class:`OnnxYolo` runs a user-supplied YOLOv7 ONNX export with ONNX Runtime: YOLOv7 letterboxing,
  RGB float [0, 1] NCHW input, either output layout (raw ``(1, N, 5+C)`` of the ``--grid`` export, or the
  NMS-included ``(N, 7)`` of ``--end2end``), thresholds, class filter, class-aware torchvision NMS, and
  boxes mapped back to the original image.
- :class:`TruthDetector` stands in for YOLO on simulator data: the true box plus seeded jitter and misses,
  deterministic per frame key, so the "no detection" path of the pipeline is exercised. It takes the true
  box and the image size, not an image.

:class:`DetectorChoice` (part of the cache config) says which of the two preprocessing runs.

Boxes are ``[u0, v0, u1, v1]`` in the image's pixel coordinates (pixel centres at integers, OpenCV; the
image covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``, see docs/conventions.md). YOLO itself works in pixel-edge
coordinates of its input (pixel ``i`` spans ``[i, i + 1]``), so mapping back also shifts by half a pixel.
The UAV box of a frame is :func:`best_box`; a frame without one is skipped and counted by the caller.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

import cv2
import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Detections:
    """Scored boxes of one image, sorted by score, highest first (the constructor sorts, stably).

    Shapes: boxes (N, 4) float64 [u0, v0, u1, v1], scores (N,) float64, class_ids (N,) int64.
    """

    boxes: np.ndarray
    scores: np.ndarray
    class_ids: np.ndarray

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)  # (N, 4), also for N = 0
        scores = np.asarray(self.scores, dtype=np.float64)
        class_ids = np.asarray(self.class_ids, dtype=np.int64)
        if scores.shape != (len(boxes),) or class_ids.shape != (len(boxes),):
            raise ValueError(
                f"Detections: expected boxes (N, 4), scores (N,), class_ids (N,), found "
                f"{np.shape(self.boxes)}, {scores.shape}, {class_ids.shape}"
            )
        order = np.argsort(-scores, kind="stable")
        for name, arr in (("boxes", boxes), ("scores", scores), ("class_ids", class_ids)):
            arr = np.ascontiguousarray(arr[order])
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @classmethod
    def empty(cls) -> Detections:
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.scores)


@runtime_checkable
class Detector(Protocol):
    """Anything that finds scored boxes in an RGB image (the truth detector sees no image; see below)."""

    def detect(self, image: np.ndarray) -> Detections:
        """Shapes: image (H, W, 3) uint8 RGB -> Detections with N boxes."""
        ...


def best_box(detections: Detections) -> np.ndarray | None:
    """The UAV box of a frame: the best-scoring accepted box, or None (skip and count the frame).

    Shapes: -> (4,) float64 [u0, v0, u1, v1] or None.
    """
    return detections.boxes[0].copy() if len(detections) else None


def check_image(image: np.ndarray) -> tuple[int, int]:
    """Check a detector input and return its ``(H, W)``; ValueError naming what was found otherwise."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        found = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"image: expected an (H, W, 3) uint8 RGB array, found {found}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image: expected a non-empty image, found shape {image.shape}")
    return image.shape[0], image.shape[1]


def clip_boxes(boxes: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """Clip boxes to the image extent ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``. Shapes: (N, 4) -> (N, 4)."""
    h, w = image_hw
    out = boxes.copy()
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], -0.5, w - 0.5)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], -0.5, h - 0.5)
    return out


# --------------------------------------------------------------------------------------- ONNX YOLOv7


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of :class:`OnnxYolo` (YOLOv7's ``detect.py`` defaults).

    ``classes``: class ids to keep (None = all); applied to each box's best class, as YOLOv7 does.
    ``input_size``: the letterbox target (long side, px); a model with a fixed input size must match it.
    ``num_threads``: ONNX Runtime intra-op threads, 0 = its default (set 1 when running several workers).
    """

    conf_threshold: float = 0.25
    iou_threshold: float = 0.45
    classes: tuple[int, ...] | None = None
    input_size: int = 640
    stride: int = 32
    pad_value: int = 114
    max_det: int = 300
    num_threads: int = 0

    def __post_init__(self) -> None:
        for name in ("conf_threshold", "iou_threshold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(
                    f"DetectorConfig.{name}: expected a value in [0, 1], found {getattr(self, name)}"
                )
        if self.stride <= 0 or self.input_size <= 0 or self.input_size % self.stride:
            raise ValueError(
                f"DetectorConfig.input_size: expected a positive multiple of stride {self.stride}, "
                f"found {self.input_size}"
            )
        if not 0 <= self.pad_value <= 255:
            raise ValueError(f"DetectorConfig.pad_value: expected 0..255, found {self.pad_value}")
        if self.max_det <= 0 or self.num_threads < 0:
            raise ValueError(
                f"DetectorConfig: expected max_det > 0 and num_threads >= 0, found {self.max_det}, {self.num_threads}"
            )


@dataclass(frozen=True)
class Letterbox:
    """The exact map between an image and the letterboxed network input that YOLOv7 builds from it.

    The image is resized to ``resized_hw`` and placed at ``offset_xy`` (px) in an ``input_hw`` canvas. Network
    coordinates are YOLO's pixel-edge ones; image coordinates have pixel centres at integers. Using the
    applied (rounded) resize per axis, rather than YOLOv7's single recomputed gain, makes the round trip exact.
    """

    image_hw: tuple[int, int]
    resized_hw: tuple[int, int]
    input_hw: tuple[int, int]
    offset_xy: tuple[int, int]

    @classmethod
    def fit(cls, image_hw: tuple[int, int], target_hw: tuple[int, int], stride: int, auto: bool) -> Letterbox:
        """YOLOv7's ``letterbox``: keep aspect, scale (up or down) to fit ``target_hw``, pad centred.

        ``auto`` pads only to the next multiple of ``stride`` (YOLOv7's rectangular inference, for models with
        dynamic input size); otherwise pads to exactly ``target_hw`` (a model with a fixed input).
        """
        h, w = image_hw
        r = min(target_hw[0] / h, target_hw[1] / w)
        new_w, new_h = int(round(w * r)), int(round(h * r))
        dw, dh = target_hw[1] - new_w, target_hw[0] - new_h
        if auto:
            dw, dh = dw % stride, dh % stride
        # YOLOv7 rounds (d/2 -+ 0.1): an odd padding pixel goes right/bottom.
        left, top = int(round(dw / 2 - 0.1)), int(round(dh / 2 - 0.1))
        return cls((h, w), (new_h, new_w), (new_h + dh, new_w + dw), (left, top))

    @property
    def scale_xy(self) -> tuple[float, float]:
        return self.resized_hw[1] / self.image_hw[1], self.resized_hw[0] / self.image_hw[0]

    def apply(self, image: np.ndarray, pad_value: int) -> np.ndarray:
        """Shapes: image (H, W, 3) uint8 -> (H_in, W_in, 3) uint8."""
        (new_h, new_w), (in_h, in_w), (left, top) = self.resized_hw, self.input_hw, self.offset_xy
        if (new_h, new_w) != self.image_hw:
            image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
        return cv2.copyMakeBorder(
            image,
            top,
            in_h - new_h - top,
            left,
            in_w - new_w - left,
            cv2.BORDER_CONSTANT,
            value=(pad_value,) * 3,
        )

    def to_network(self, boxes_img: np.ndarray) -> np.ndarray:
        """Image boxes (centres at integers) -> network-input boxes (edges at integers). Shapes: (N, 4)."""
        a, b = self._affine()
        return (np.asarray(boxes_img, dtype=np.float64) + 0.5) * a + b

    def to_image(self, boxes_net: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_network` (no clipping). Shapes: (N, 4) -> (N, 4)."""
        a, b = self._affine()
        return (np.asarray(boxes_net, dtype=np.float64) - b) / a - 0.5

    def _affine(self) -> tuple[np.ndarray, np.ndarray]:
        sx, sy = self.scale_xy
        left, top = self.offset_xy
        return np.array([sx, sy, sx, sy]), np.array([left, top, left, top], dtype=np.float64)


class OnnxYolo:
    """A frozen YOLOv7 ONNX export run on the CPU with ONNX Runtime (see the module docstring).

    Picklable (the session is rebuilt from ``path`` in the receiving process), for worker pools.
    """

    def __init__(self, path: str | Path, config: DetectorConfig | None = None) -> None:
        import onnxruntime as ort  # heavy; only needed here

        self.path = Path(path)
        self.config = config or DetectorConfig()
        if not self.path.is_file():
            raise ValueError(f"{self.path}: YOLOv7 ONNX file not found")
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.config.num_threads
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                str(self.path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        # ORT's error classes derive straight from Exception and live in a private module.
        except Exception as exc:
            raise ValueError(f"{self.path}: not a loadable ONNX model ({exc})") from exc
        inputs = self._session.get_inputs()
        in_shape = inputs[0].shape if len(inputs) == 1 else None
        if in_shape is None or len(in_shape) != 4 or in_shape[1] not in (3, "3"):
            found = [(i.name, i.shape) for i in inputs]
            raise ValueError(f"{self.path}: expected one (1, 3, H, W) image input, found {found}")
        self._input_name = inputs[0].name
        self._input_dtype = np.float16 if inputs[0].type == "tensor(float16)" else np.float32
        h_in, w_in = in_shape[2], in_shape[3]
        self._fixed_hw = (h_in, w_in) if isinstance(h_in, int) and isinstance(w_in, int) else None
        if self._fixed_hw is not None and max(self._fixed_hw) != self.config.input_size:
            raise ValueError(
                f"{self.path}: the model's input is fixed at {h_in}x{w_in} but input_size is "
                f"{self.config.input_size}; set input_size: {max(self._fixed_hw)}"
            )
        out_shape = self._session.get_outputs()[0].shape
        if out_shape is not None and len(out_shape) not in (2, 3):
            raise ValueError(_layout_error(self.path, out_shape))

    def __reduce__(self):
        return (type(self), (self.path, self.config))

    def letterbox_for(self, image_hw: tuple[int, int]) -> Letterbox:
        """The letterbox this detector applies to an image of size ``image_hw``."""
        size = self.config.input_size
        target = self._fixed_hw or (size, size)
        return Letterbox.fit(image_hw, target, self.config.stride, auto=self._fixed_hw is None)

    def detect(self, image: np.ndarray) -> Detections:
        """Shapes: image (H, W, 3) uint8 RGB -> Detections (boxes in ``image`` pixels, clipped to it).

        Boxes left with no area after clipping (they lay in the letterbox padding) are dropped.
        """
        image_hw = check_image(image)
        lb = self.letterbox_for(image_hw)
        canvas = lb.apply(image, self.config.pad_value)
        x = (canvas.transpose(2, 0, 1)[None].astype(np.float32) / 255).astype(
            self._input_dtype
        )  # (1, 3, H, W)
        output = np.asarray(self._session.run(None, {self._input_name: x})[0])
        boxes_net, scores, class_ids = decode_yolo_output(output, self.path, self.config.conf_threshold)
        keep = scores > self.config.conf_threshold
        if self.config.classes is not None:
            keep &= np.isin(class_ids, self.config.classes)
        boxes_net, scores, class_ids = boxes_net[keep], scores[keep], class_ids[keep]
        keep = nms(boxes_net, scores, class_ids, self.config.iou_threshold)[: self.config.max_det]
        boxes_img = clip_boxes(lb.to_image(boxes_net[keep]), image_hw)
        inside = (boxes_img[:, 2] > boxes_img[:, 0]) & (boxes_img[:, 3] > boxes_img[:, 1])  # not all padding
        return Detections(boxes_img[inside], scores[keep][inside], class_ids[keep][inside])


def decode_yolo_output(
    output: np.ndarray, source: object = "output", min_score: float = -np.inf
) -> tuple[np.ndarray, ...]:
    """Boxes (network coordinates, xyxy), scores and best class ids from either YOLOv7 output layout.

    The layout is chosen by rank: rank 3 = raw ``(1, N, 5+C)`` [cx, cy, w, h, obj, cls_0..cls_C-1] with
    score = obj * best class score; rank 2 = NMS-included ``(N, 7)`` [batch, x0, y0, x1, y1, class, score].
    Rows whose objectness (raw) or score (NMS) is not above ``min_score`` are dropped first, as YOLOv7's
    ``non_max_suppression`` does (class scores are sigmoids, so obj * cls <= obj): that skips most of the
    ~25k raw rows of a 640 px input.

    Shapes: -> boxes (N, 4) float64, scores (N,) float64, class_ids (N,) int64.
    """
    out = output
    if out.ndim == 3 and out.shape[0] == 1 and out.shape[2] >= 6:
        _check_finite(out[0, :, 4], source)
        pred = out[0][out[0, :, 4] > min_score].astype(np.float64)  # (N, 5 + C)
        cls_scores = pred[:, 5:] * pred[:, 4:5]  # (N, C), YOLOv7: conf = obj_conf * cls_conf
        class_ids = cls_scores.argmax(axis=1)
        scores = np.take_along_axis(cls_scores, class_ids[:, None], axis=1)[:, 0]
        cx, cy, w, h = pred[:, :4].T
        boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)  # (N, 4)
    elif out.ndim == 2 and out.shape[1] == 7:
        _check_finite(out[:, 6], source)
        out = out[(out[:, 0] == 0) & (out[:, 6] > min_score)].astype(np.float64)  # batch 0: we run one image
        boxes, class_ids, scores = out[:, 1:5], out[:, 5], out[:, 6]
    else:
        raise ValueError(_layout_error(source, out.shape))
    _check_finite(boxes, source)
    _check_finite(scores, source)
    return boxes, scores, np.rint(class_ids).astype(np.int64)


def _check_finite(values: np.ndarray, source: object) -> None:
    if not np.isfinite(values).all():
        raise ValueError(f"{source}: the model output contains non-finite values")


def _layout_error(source: object, shape) -> str:
    hint = " (rank 5: a YOLOv7 export without --grid; re-export with --grid)" if len(shape) == 5 else ""
    return (
        f"{source}: unrecognised YOLOv7 output layout {tuple(shape)}; expected raw (1, N, 5+C) or "
        f"NMS-included (N, 7){hint}"
    )


def nms(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Class-aware NMS (``torchvision.ops.batched_nms``): indices kept, by decreasing score.

    Shapes: boxes (N, 4) xyxy, scores (N,), class_ids (N,) -> (K,) int64.
    """
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    import torch  # here, not at module level: truth-detector workers then never load torch (~2 s each)
    import torchvision

    keep = torchvision.ops.batched_nms(
        torch.from_numpy(boxes), torch.from_numpy(scores), torch.from_numpy(class_ids), iou_threshold
    )
    return keep.numpy()


# --------------------------------------------------------------------------------------- simulator truth


@dataclass(frozen=True)
class TruthDetectorConfig:
    """Settings of :class:`TruthDetector`.

    ``jitter``: std of the centre shift (per axis, as a fraction of the box's width/height) and of the log
    of each side's scale factor. ``miss_prob``: probability that a frame with a box gives no detection.
    ``min_box_px``: boxes narrower or lower than this (after jitter and clipping) are not detected.
    """

    jitter: float = 0.05
    miss_prob: float = 0.0
    min_box_px: float = 2.0
    seed: int = 0
    score: float = 1.0
    class_id: int = 0

    def __post_init__(self) -> None:
        if self.jitter < 0 or not 0.0 <= self.miss_prob <= 1.0 or self.min_box_px < 0 or self.seed < 0:
            raise ValueError(
                "TruthDetectorConfig: expected jitter >= 0, miss_prob in [0, 1], min_box_px >= 0, seed >= 0, "
                f"found {self.jitter}, {self.miss_prob}, {self.min_box_px}, {self.seed}"
            )


class TruthDetector:
    """Simulator boxes with seeded jitter and misses; the same key always gives the same answer.

    It sees no image: :meth:`detect` takes the frame's true box and the image size. Randomness comes from
    ``(seed, sha256(repr(key)))``, so results do not depend on call order or process; a key whose ``repr``
    holds a memory address is refused.
    """

    def __init__(self, config: TruthDetectorConfig | None = None) -> None:
        self.config = config or TruthDetectorConfig()

    def detect(self, true_box: np.ndarray | None, image_hw: tuple[int, int], *, key: object) -> Detections:
        """The detection of one frame: ``true_box`` (4,) in the image's pixel coordinates, or ``None`` when
        the UAV is not in view; ``image_hw`` the image's (H, W). -> Detections with 0 or 1 box (clipped)."""
        if key is None:
            raise ValueError("key: TruthDetector needs the frame's key (sample or timestamp), found None")
        rng = frame_rng(self.config.seed, key)
        if true_box is None:
            return Detections.empty()
        box = np.asarray(true_box, dtype=np.float64)
        if box.shape != (4,) or not np.isfinite(box).all() or box[2] <= box[0] or box[3] <= box[1]:
            raise ValueError(
                f"true box of {key!r}: expected a finite (4,) box u0<u1, v0<v1, found {true_box!r}"
            )
        miss, noise = rng.random(), rng.standard_normal(4)  # always both: jitter does not depend on miss_prob
        if miss < self.config.miss_prob:
            return Detections.empty()
        w, h = box[2] - box[0], box[3] - box[1]
        j = self.config.jitter
        cu, cv = (box[0] + box[2]) / 2 + j * w * noise[0], (box[1] + box[3]) / 2 + j * h * noise[1]
        w, h = w * np.exp(j * noise[2]), h * np.exp(j * noise[3])
        jittered = clip_boxes(np.array([[cu - w / 2, cv - h / 2, cu + w / 2, cv + h / 2]]), image_hw)
        size = jittered[0, 2:] - jittered[0, :2]
        if (size < max(self.config.min_box_px, 1e-9)).any():
            return Detections.empty()
        return Detections(jittered, [self.config.score], [self.config.class_id])


def frame_rng(seed: int, key: object) -> np.random.Generator:
    """A generator that depends only on ``seed`` and the stable ``repr`` of ``key``."""
    text = repr(key)
    if " at 0x" in text:
        raise ValueError(
            f"key: expected a value with a stable repr (str, int, tuple, dataclass), found {text}"
        )
    digest = hashlib.sha256(text.encode()).digest()
    return np.random.default_rng([seed, int.from_bytes(digest[:8], "little")])


# ------------------------------------------------------------------------------------ the choice


@dataclass(frozen=True)
class DetectorChoice:
    """Which detector preprocessing runs, and its settings (part of ``CacheConfig``).

    ``kind``: ``truth`` (the simulator's ``bbox/`` files through :class:`TruthDetector`, configured by
    ``truth``) or ``onnx`` (a YOLOv7 export at ``path`` through :class:`OnnxYolo`, configured by ``onnx``).
    """

    kind: Literal["truth", "onnx"] = "truth"
    path: str | None = None
    onnx: DetectorConfig = DetectorConfig()
    truth: TruthDetectorConfig = TruthDetectorConfig()

    def __post_init__(self) -> None:
        if self.kind not in ("truth", "onnx"):
            raise ValueError(f"DetectorChoice.kind: expected 'truth' or 'onnx', found {self.kind!r}")
        if (self.kind == "onnx") != bool(self.path):
            raise ValueError(
                f"DetectorChoice.path: an onnx detector needs the model path, truth takes none, found "
                f"kind {self.kind!r} path {self.path!r}"
            )

    @property
    def is_truth(self) -> bool:
        return self.kind == "truth"

    def parse(self, spec: str) -> DetectorChoice:
        """This choice with the CLI's ``--detector`` (``truth`` or ``onnx:PATH``) applied; settings are kept."""
        if spec == "truth":
            return replace(self, kind="truth", path=None)
        if spec.startswith("onnx:") and len(spec) > len("onnx:"):
            return replace(self, kind="onnx", path=spec[len("onnx:") :])
        raise ValueError(f"--detector: expected 'truth' or 'onnx:PATH', found {spec!r}")

    def build_onnx(self) -> OnnxYolo:
        """The ONNX detector of an ``onnx`` choice (the truth detector is built by its user, see above)."""
        if self.is_truth:
            raise ValueError("DetectorChoice.build_onnx: the choice is the truth detector")
        return OnnxYolo(self.path, self.onnx)
