"""prinet.preprocess.detect: YOLOv7 ONNX decoding/letterboxing with tiny exported models, and TruthDetector."""

from __future__ import annotations

import pickle
import warnings
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
import torch

from prinet.config import ConfigError, from_dict
from prinet.preprocess.detect import (
    Detections,
    DetectorChoice,
    DetectorConfig,
    Letterbox,
    OnnxYolo,
    TruthDetector,
    TruthDetectorConfig,
    best_box,
    decode_yolo_output,
)

SIZES_HW = [(480, 640), (481, 640), (300, 1000), (721, 403), (960, 2560), (33, 17), (500, 333), (640, 640)]


def yolov7_letterbox(img, new_shape=(640, 640), color=(114, 114, 114), auto=True, stride=32):
    """YOLOv7's utils/datasets.py ``letterbox`` (scaleFill=False, scaleup=True), verbatim in substance."""
    shape = img.shape[:2]
    r = min(new_shape[0] / shape[0], new_shape[1] / shape[1])
    new_unpad = int(round(shape[1] * r)), int(round(shape[0] * r))
    dw, dh = new_shape[1] - new_unpad[0], new_shape[0] - new_unpad[1]
    if auto:
        dw, dh = np.mod(dw, stride), np.mod(dh, stride)
    dw /= 2
    dh /= 2
    if shape[::-1] != new_unpad:
        img = cv2.resize(img, new_unpad, interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=color)
    return img, new_unpad, (left, top)


def ref_to_network(boxes_img, image_hw, new_shape=(640, 640), auto=True):
    """Image boxes (pixel centres at integers) -> YOLO input boxes (pixel edges at integers), by hand."""
    h, w = image_hw
    _, (new_w, new_h), (left, top) = yolov7_letterbox(np.zeros((h, w, 3), np.uint8), new_shape, auto=auto)
    b = np.asarray(boxes_img, dtype=np.float64)
    sx, sy = new_w / w, new_h / h
    return np.stack(
        [
            (b[:, 0] + 0.5) * sx + left,
            (b[:, 1] + 0.5) * sy + top,
            (b[:, 2] + 0.5) * sx + left,
            (b[:, 3] + 0.5) * sy + top,
        ],
        axis=1,
    )


class FixedOutput(torch.nn.Module):
    """Ignores its input's values and returns a fixed tensor (the graph still depends on the input)."""

    def __init__(self, out: np.ndarray) -> None:
        super().__init__()
        self.out = np.asarray(out, dtype=np.float32).tolist()

    def forward(self, x):
        return x.new_tensor(self.out) + 0 * x.mean()


class ProbePixels(torch.nn.Module):
    """Raw layout; box 0's class scores are the input's (R, G, B) at (row 30, col 10), box 1's at (5, 5)."""

    def forward(self, x):
        one = x.new_ones(())
        rows = [
            torch.cat([x.new_tensor([20.0, 30.0, 8.0, 8.0]), one[None], x[0, :, 30, 10]]),
            torch.cat([x.new_tensor([50.0, 30.0, 8.0, 8.0]), one[None], x[0, :, 5, 5]]),
        ]
        return torch.stack(rows)[None]  # (1, 2, 8)


class ProbeCorner(torch.nn.Module):
    """NMS layout; one 8x8 box in the bottom-right corner of whatever input it is given."""

    def forward(self, x):
        hw = torch._shape_as_tensor(x)[2:].to(x.dtype)
        zero = x.new_zeros(())
        row = torch.stack([zero, hw[1] - 8, hw[0] - 8, hw[1], hw[0], zero, zero + 0.9])
        return row[None] + 0 * x.mean()  # (1, 7)


def export(module: torch.nn.Module, path, input_hw=None) -> str:
    """torch.onnx legacy (TorchScript) export, opset 17; dynamic H, W unless ``input_hw`` is given."""
    dynamic = None if input_hw else {"images": {2: "h", 3: "w"}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            torch.zeros(1, 3, *(input_hw or (64, 64))),
            str(path),
            opset_version=17,
            dynamo=False,
            input_names=["images"],
            output_names=["output"],
            dynamic_axes=dynamic,
        )
    return str(path)


def raw_rows(boxes_xyxy, obj, cls):
    """Raw YOLOv7 rows [cx, cy, w, h, obj, cls...] from xyxy boxes. Shapes: -> (1, N, 5 + C)."""
    b = np.asarray(boxes_xyxy, dtype=np.float64)
    cxcywh = np.stack(
        [(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], 1
    )
    return np.concatenate([cxcywh, np.asarray(obj)[:, None], np.asarray(cls)], axis=1)[None]


def nms_rows(boxes_xyxy, class_ids, scores):
    """NMS-included export rows [batch, x0, y0, x1, y1, class, score]. Shapes: -> (N, 7)."""
    n = len(scores)
    return np.column_stack([np.zeros(n), boxes_xyxy, class_ids, scores])


def image(hw, rgb=(90, 120, 30)):
    return np.broadcast_to(np.array(rgb, np.uint8), (*hw, 3)).copy()


# ------------------------------------------------------------------------------------------ letterbox


@pytest.mark.parametrize("auto", [True, False])
@pytest.mark.parametrize("target_hw", [(640, 640), (384, 640)])
def test_letterbox_matches_yolov7(auto, target_hw):
    rng = np.random.default_rng(0)
    for hw in SIZES_HW:
        img = rng.integers(0, 256, (*hw, 3), dtype=np.uint8)
        expected, (new_w, new_h), (left, top) = yolov7_letterbox(img, target_hw, auto=auto)
        lb = Letterbox.fit(hw, target_hw, 32, auto=auto)
        assert lb.resized_hw == (new_h, new_w) and lb.offset_xy == (left, top), hw
        out = lb.apply(img, 114)
        assert out.shape == expected.shape and lb.input_hw == expected.shape[:2]
        assert np.array_equal(out, expected), hw
        if auto:
            assert out.shape[0] % 32 == 0 and out.shape[1] % 32 == 0
        else:
            assert out.shape[:2] == target_hw


def test_letterbox_round_trip_and_oracle():
    rng = np.random.default_rng(1)
    for hw in SIZES_HW:
        h, w = hw
        u0, v0 = rng.uniform(-0.5, w - 1, 20), rng.uniform(-0.5, h - 1, 20)
        boxes = np.stack([u0, v0, rng.uniform(u0, w - 0.5), rng.uniform(v0, h - 0.5)], axis=1)
        for auto in (True, False):
            lb = Letterbox.fit(hw, (640, 640), 32, auto=auto)
            net = lb.to_network(boxes)
            np.testing.assert_allclose(net, ref_to_network(boxes, hw, auto=auto), atol=1e-9)
            np.testing.assert_allclose(lb.to_image(net), boxes, atol=1e-9)
            # The whole image maps onto the resized content area of the input.
            whole = lb.to_network([[-0.5, -0.5, w - 0.5, h - 0.5]])[0]
            (rh, rw), (left, top) = lb.resized_hw, lb.offset_xy
            np.testing.assert_allclose(whole, [left, top, left + rw, top + rh], atol=1e-9)


@pytest.mark.parametrize("hw", [(300, 1000), (721, 403), (33, 17)])
def test_letterbox_puts_content_where_to_network_says(hw):
    """A white block in the image lands in the input where the box map predicts (checked per pixel)."""
    h, w = hw
    r0, r1, c0, c1 = h // 4, h // 2, w // 3, (2 * w) // 3
    img = np.zeros((h, w, 3), np.uint8)
    img[r0 : r1 + 1, c0 : c1 + 1] = 255
    lb = Letterbox.fit(hw, (640, 640), 32, auto=False)
    out = lb.apply(img, 0)[..., 0].astype(int)
    # Source-image position (pixel centres at integers) of each input pixel centre (edges at integers).
    j = np.arange(lb.input_hw[1]) + 0.5
    i = np.arange(lb.input_hw[0]) + 0.5
    src_u = lb.to_image(np.stack([j, j, j, j], 1))[:, 0]
    src_v = lb.to_image(np.stack([i, i, i, i], 1))[:, 1]
    row, col = out[np.argmin(np.abs(src_v - (r0 + r1) / 2))], out[:, np.argmin(np.abs(src_u - (c0 + c1) / 2))]
    assert (row[(src_u >= c0) & (src_u <= c1)] == 255).all()
    assert (row[(src_u < c0 - 1) | (src_u > c1 + 1)] == 0).all()
    assert (col[(src_v >= r0) & (src_v <= r1)] == 255).all()
    assert (col[(src_v < r0 - 1) | (src_v > r1 + 1)] == 0).all()


# ------------------------------------------------------------------------------------------ OnnxYolo


@pytest.mark.parametrize("hw", [(480, 640), (300, 1000), (721, 403)])
def test_both_layouts_recover_boxes_in_image_coordinates(tmp_path, hw):
    h, w = hw
    truth = np.array(
        [[0.3 * w, 0.2 * h, 0.5 * w, 0.45 * h], [10.25, 20.5, 40.75, 60.0], [0.6 * w, 0.6 * h, w - 3, h - 2]]
    )
    net = ref_to_network(truth, hw)
    scores = np.array([0.9, 0.6, 0.4])
    cls = np.array([[0.9, 0.1], [0.2, 1.0], [1.0, 0.3]])  # best class, then score = obj * best
    raw = OnnxYolo(export(FixedOutput(raw_rows(net, scores / cls.max(1), cls)), tmp_path / "raw.onnx"))
    end2end = OnnxYolo(export(FixedOutput(nms_rows(net, [0, 1, 0], scores)), tmp_path / "nms.onnx"))
    for det in (raw, end2end):
        found = det.detect(image(hw))
        np.testing.assert_allclose(found.boxes, truth, atol=2e-3 * max(hw) / 640 + 1e-4)  # float32 in the net
        np.testing.assert_allclose(found.scores, scores, atol=1e-6)
        assert found.class_ids.tolist() == [0, 1, 0] and found.boxes.dtype == np.float64
    a, b = raw.detect(image(hw)), end2end.detect(image(hw))
    np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-3)
    assert a.class_ids.tolist() == b.class_ids.tolist()


def test_thresholds_class_filter_and_nms(tmp_path):
    hw = (640, 640)  # identity letterbox: network box [x0..x1] is image box [x0 - 0.5 .. x1 - 0.5]
    boxes = np.array(
        [
            [100, 100, 200, 200],  # 0: cls 0, 0.9
            [105, 105, 205, 205],  # 1: cls 0, 0.8, IoU 0.82 with 0 -> suppressed
            [100, 100, 200, 200],  # 2: cls 1, 0.7, same place, other class -> kept
            [180, 100, 280, 200],  # 3: cls 0, 0.6, IoU 0.11 with 0 -> kept
            [400, 400, 450, 450],  # 4: cls 0, obj 0.5 x cls 0.6 = 0.30 > 0.25 -> kept
            [500, 400, 550, 450],  # 5: cls 1, obj 0.9 x cls 0.2 = 0.18 -> dropped by conf
            [500, 500, 550, 550],  # 6: cls 0, obj 0.2 x cls 0.9 = 0.18 -> dropped by conf
        ],
        dtype=np.float64,
    )
    obj = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.9, 0.2])
    cls = np.array([[1, 0], [1, 0], [0, 1], [1, 0], [0.6, 0.1], [0.1, 0.2], [0.9, 0]])
    path = export(FixedOutput(raw_rows(boxes, obj, cls)), tmp_path / "m.onnx")
    found = OnnxYolo(path).detect(image(hw))
    np.testing.assert_allclose(found.scores, [0.9, 0.7, 0.6, 0.3], atol=1e-6)
    assert found.class_ids.tolist() == [0, 1, 0, 0]
    np.testing.assert_allclose(found.boxes, boxes[[0, 2, 3, 4]] - 0.5, atol=1e-4)
    only1 = OnnxYolo(path, DetectorConfig(classes=(1,))).detect(image(hw))
    assert only1.class_ids.tolist() == [1] and np.allclose(only1.scores, [0.7])
    strict = OnnxYolo(path, DetectorConfig(conf_threshold=0.5, iou_threshold=0.05)).detect(image(hw))
    assert strict.class_ids.tolist() == [0, 1] and np.allclose(
        strict.scores, [0.9, 0.7]
    )  # IoU 0.11 > 0.05: 3 goes
    loose = OnnxYolo(path, DetectorConfig(conf_threshold=0.1, iou_threshold=0.9, max_det=6)).detect(image(hw))
    np.testing.assert_allclose(loose.scores, [0.9, 0.8, 0.7, 0.6, 0.3, 0.18], atol=1e-6)  # nothing suppressed
    np.testing.assert_allclose(best_box(found), boxes[0] - 0.5, atol=1e-4)
    none = OnnxYolo(path, DetectorConfig(conf_threshold=0.95)).detect(image(hw))
    assert len(none) == 0 and none.boxes.shape == (0, 4) and best_box(none) is None


def test_boxes_are_clipped_to_the_image(tmp_path):
    hw = (300, 1000)  # auto letterbox: input 192 x 640, no padding, scale 0.64
    net = np.array(
        [[-50.0, -20, 100, 100], [600, 150, 700, 400], [650, 10, 700, 50]]
    )  # the last: off the image
    det = OnnxYolo(export(FixedOutput(nms_rows(net, [0, 0, 1], [0.9, 0.8, 0.95])), tmp_path / "m.onnx"))
    assert det.letterbox_for(hw).input_hw == (192, 640)
    found = det.detect(image(hw))
    np.testing.assert_allclose(
        found.boxes,
        [
            [-0.5, -0.5, 100 / 0.64 - 0.5, 100 / 0.64 - 0.5],
            [600 / 0.64 - 0.5, 150 / 0.64 - 0.5, 999.5, 299.5],
        ],
        atol=1e-9,
    )


def test_input_is_rgb_unit_range_letterboxed_nchw(tmp_path):
    # Fixed 64x64 input, 32x64 image: 16 rows of padding on top. (row 30, col 10) is image pixel (14, 10).
    det = OnnxYolo(
        export(ProbePixels(), tmp_path / "p.onnx", input_hw=(64, 64)), DetectorConfig(input_size=64)
    )
    img = image((32, 64), rgb=(200, 200, 200))
    img[14, 10] = (10, 50, 200)
    found = det.detect(img)
    # Box 0 reads the image pixel: best class 2 (blue) with score 200/255; BGR input would give class 0.
    # Box 1 reads the padding: 114/255 in every channel (ties -> class 0).
    assert found.class_ids.tolist() == [2, 0]
    np.testing.assert_allclose(found.scores, [200 / 255, 114 / 255], atol=1e-6)
    np.testing.assert_allclose(found.boxes[0], [16 - 0.5, 26 - 16 - 0.5, 24 - 0.5, 34 - 16 - 0.5], atol=1e-5)


def test_dynamic_input_gets_the_stride_aligned_letterbox(tmp_path):
    det = OnnxYolo(export(ProbeCorner(), tmp_path / "c.onnx"))
    found = det.detect(image((300, 1000)))  # input 192 x 640: the corner box is the image's corner
    np.testing.assert_allclose(found.boxes, [[632 / 0.64 - 0.5, 184 / 0.64 - 0.5, 999.5, 299.5]], atol=1e-4)
    restored = pickle.loads(pickle.dumps(det))
    np.testing.assert_allclose(restored.detect(image((300, 1000))).boxes, found.boxes)


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="missing.onnx: YOLOv7 ONNX file not found"):
        OnnxYolo(tmp_path / "missing.onnx")
    (tmp_path / "bad.onnx").write_bytes(b"not a protobuf")
    with pytest.raises(ValueError, match="bad.onnx: not a loadable ONNX model"):
        OnnxYolo(tmp_path / "bad.onnx")
    path = export(FixedOutput(nms_rows([[1.0, 1, 9, 9]], [0], [0.9])), tmp_path / "m.onnx")
    det = OnnxYolo(path)
    for bad, found in [
        (np.zeros((32, 32), np.uint8), r"\(32, 32\) uint8"),
        (np.zeros((32, 32, 4), np.uint8), r"\(32, 32, 4\) uint8"),
        (np.zeros((32, 32, 3), np.float32), r"\(32, 32, 3\) float32"),
    ]:
        with pytest.raises(
            ValueError, match=rf"image: expected an \(H, W, 3\) uint8 RGB array, found {found}"
        ):
            det.detect(bad)
    with pytest.raises(ValueError, match=r"fixed at 64x64 but input_size is 640; set input_size: 64"):
        OnnxYolo(export(ProbePixels(), tmp_path / "p.onnx", input_hw=(64, 64)))
    odd = export(FixedOutput(np.zeros((1, 5, 4))), tmp_path / "odd.onnx")
    with pytest.raises(ValueError, match=r"odd.onnx: unrecognised YOLOv7 output layout \(1, 5, 4\)"):
        OnnxYolo(odd).detect(image((64, 64)))
    grid = export(FixedOutput(np.zeros((1, 3, 2, 2, 85))), tmp_path / "grid.onnx")
    with pytest.raises(ValueError, match=r"\(1, 3, 2, 2, 85\).*re-export with --grid"):
        OnnxYolo(grid)
    with pytest.raises(ValueError, match=r"unrecognised YOLOv7 output layout \(4, 6\)"):
        decode_yolo_output(np.zeros((4, 6)))
    for nan_at in ([0, 0, 4], [0, 1, 0], [0, 1, 6]):  # objectness, box, class score
        raw = raw_rows([[1.0, 1, 9, 9], [2.0, 2, 8, 8]], [0.9, 0.9], [[0.5, 0.5], [0.5, 0.5]])
        raw[tuple(nan_at)] = np.nan
        with pytest.raises(ValueError, match="non-finite"):
            decode_yolo_output(raw, min_score=0.25)
    with pytest.raises(ValueError, match="non-finite"):
        decode_yolo_output(nms_rows([[1.0, 1, 9, 9]], [0], [np.nan]))


def test_config_loads_strictly():
    cfg = from_dict(DetectorConfig, {"conf_threshold": 0.4, "classes": [0, 4], "input_size": 1280})
    assert cfg == DetectorConfig(conf_threshold=0.4, classes=(0, 4), input_size=1280)
    with pytest.raises(ConfigError, match="unknown key 'conf'"):
        from_dict(DetectorConfig, {"conf": 0.4})
    with pytest.raises(ValueError, match="input_size: expected a positive multiple of stride 32, found 650"):
        DetectorConfig(input_size=650)
    with pytest.raises(ValueError, match="iou_threshold: expected a value in"):
        DetectorConfig(iou_threshold=1.5)
    assert from_dict(TruthDetectorConfig, {"miss_prob": 0.1, "seed": 0}).miss_prob == 0.1
    with pytest.raises(ValueError, match="miss_prob in"):
        TruthDetectorConfig(miss_prob=2.0)


def test_detections_sort_and_validate():
    d = Detections([[0, 0, 1, 1], [2, 2, 3, 3], [4, 4, 5, 5]], [0.2, 0.9, 0.5], [1, 2, 3])
    assert d.scores.tolist() == [0.9, 0.5, 0.2] and d.class_ids.tolist() == [2, 3, 1]
    assert d.boxes[0].tolist() == [2, 2, 3, 3] and not d.boxes.flags.writeable
    with pytest.raises(ValueError, match="Detections: expected boxes"):
        Detections(np.zeros((2, 4)), np.zeros(3), np.zeros(2))


# ------------------------------------------------------------------------------------------ TruthDetector


@dataclass(frozen=True)
class Key:
    sequence: str
    t: float


TRUE_BOX = np.array([400.0, 200.0, 500.0, 250.0])  # 100 x 50 px
FRAME_HW = (480, 960)  # TruthDetector sees the image size only


def lookup(key):
    return None if key.t < 0 else TRUE_BOX


def truth(det: TruthDetector, key, box_of=lookup) -> Detections:
    """What the pipeline does: the frame's true box and image size, keyed by the frame."""
    return det.detect(box_of(key), FRAME_HW, key=key)


def test_truth_detector_is_deterministic_and_order_free():
    cfg = TruthDetectorConfig(jitter=0.1, miss_prob=0.3, seed=0)
    keys = [Key("s1", 0.1 * i) for i in range(50)]
    a = [best_box(truth(TruthDetector(cfg), k)) for k in keys]
    det = TruthDetector(cfg)
    b = {k: best_box(truth(det, k)) for k in reversed(keys)}
    for k, box in zip(keys, a):
        assert (box is None and b[k] is None) or np.array_equal(box, b[k])
    assert 25 < len({tuple(x) for x in a if x is not None}) == sum(x is not None for x in a)  # keys differ
    seed0, seed1 = (TruthDetector(TruthDetectorConfig(jitter=0.1, seed=s)) for s in (0, 1))
    assert not any(np.array_equal(truth(seed0, k).boxes, truth(seed1, k).boxes) for k in keys)


def test_truth_detector_miss_rate_and_jitter_statistics():
    n, p, j = 4000, 0.2, 0.05
    keys = [Key("seq", i / 10) for i in range(n)]
    missing = TruthDetector(TruthDetectorConfig(jitter=j, miss_prob=p))
    boxes = [best_box(truth(missing, k)) for k in keys]
    misses = sum(b is None for b in boxes)
    assert abs(misses - n * p) < 4.5 * np.sqrt(n * p * (1 - p))  # binomial bound
    # Jitter does not depend on miss_prob: a box that survives equals the miss_prob = 0 one.
    full = TruthDetector(TruthDetectorConfig(jitter=j, miss_prob=0.0))
    all_boxes = np.array([best_box(truth(full, k)) for k in keys])
    kept = np.array([b is not None for b in boxes])
    np.testing.assert_array_equal(np.array([b for b in boxes if b is not None]), all_boxes[kept])
    w, h = all_boxes[:, 2] - all_boxes[:, 0], all_boxes[:, 3] - all_boxes[:, 1]
    du = ((all_boxes[:, 0] + all_boxes[:, 2]) / 2 - 450) / 100
    dv = ((all_boxes[:, 1] + all_boxes[:, 3]) / 2 - 225) / 50
    stats = np.stack([du, dv, np.log(w / 100), np.log(h / 50)])  # (4, n)
    assert (np.abs(stats.mean(axis=1)) < 4.5 * j / np.sqrt(n)).all()
    assert (np.abs(stats.std(axis=1) / j - 1) < 0.08).all()
    assert (np.abs(np.corrcoef(stats) - np.eye(4)) < 0.1).all()  # independent draws per axis


def test_truth_detector_edge_cases():
    exact = TruthDetector(TruthDetectorConfig(jitter=0.0, score=0.8, class_id=3))
    d = truth(exact, Key("a", 1.0))
    assert (
        d.boxes.tolist() == [TRUE_BOX.tolist()] and d.scores.tolist() == [0.8] and d.class_ids.tolist() == [3]
    )
    assert len(truth(exact, Key("a", -1.0))) == 0  # no true box -> no detection
    assert all(
        len(truth(TruthDetector(TruthDetectorConfig(miss_prob=1.0)), Key("a", t))) == 0 for t in range(20)
    )
    flat = TruthDetector(TruthDetectorConfig(jitter=0.0))
    assert flat.detect(np.array([900.0, 450, 1000, 500]), FRAME_HW, key=1).boxes.tolist() == [
        [900.0, 450, 959.5, 479.5]
    ]
    tiny = TruthDetector(TruthDetectorConfig(jitter=0.0, min_box_px=2.0))
    assert len(tiny.detect(np.array([10.0, 10, 11.5, 20]), FRAME_HW, key=1)) == 0
    outside = TruthDetector(TruthDetectorConfig(jitter=0.0, min_box_px=0.0))
    assert len(outside.detect(np.array([1000.0, 10, 1010, 20]), FRAME_HW, key=1)) == 0
    with pytest.raises(ValueError, match="stable repr"):
        exact.detect(TRUE_BOX, FRAME_HW, key=object())
    with pytest.raises(ValueError, match="TruthDetector needs the frame's key"):
        exact.detect(TRUE_BOX, FRAME_HW, key=None)
    with pytest.raises(ValueError, match=r"true box of 5: expected a finite \(4,\) box"):
        TruthDetector().detect(np.array([5.0, 5, 1, 1]), FRAME_HW, key=5)


def test_detector_choice(tmp_path):
    assert DetectorChoice().is_truth and DetectorChoice().parse("truth") == DetectorChoice()
    path = export(FixedOutput(nms_rows([[1.0, 1, 9, 9]], [0], [0.9])), tmp_path / "m.onnx")
    choice = DetectorChoice(onnx=DetectorConfig(conf_threshold=0.5)).parse(f"onnx:{path}")
    assert choice.kind == "onnx" and choice.path == str(path)
    det = choice.build_onnx()
    assert isinstance(det, OnnxYolo) and det.config.conf_threshold == 0.5
    with pytest.raises(ValueError, match="the choice is the truth detector"):
        DetectorChoice().build_onnx()
    with pytest.raises(ValueError, match="an onnx detector needs the model path"):
        DetectorChoice(kind="onnx")
    for bad in ("yolo", "onnx:", "Truth"):
        with pytest.raises(ValueError, match=r"--detector: expected 'truth' or 'onnx:PATH'"):
            DetectorChoice().parse(bad)
