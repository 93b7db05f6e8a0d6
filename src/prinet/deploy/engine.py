"""The two halves of a trained model as deployed: the edge part (inputs -> ``z``, ``y_img``) and the server part
(``z``, ``y_img``, box centre -> LiDAR-frame position, and its per-axis sigma; for a run with a class head also
the class probabilities, ``softmax(classify(z))``, from the same ``z``), each runnable on PyTorch or ONNX
Runtime. The sigma is the run's calibrated table (:mod:`prinet.train.uncertainty`) applied to the position and
the frame's ``empty`` flag (no LiDAR point in its depth view), outside the graphs.

Both parts call the model's own ``encode`` / ``regress`` and the run's :class:`~prinet.train.targets.TargetSpace`
(nothing is re-implemented), so the position a server returns is the one ``prinet evaluate`` computes.

Float32 results of a matrix product depend on how many rows share it, so the server part always runs on
:data:`PAD_ROWS`-row blocks (padded with zeros): a request's position is then the same bits whichever other
requests the server batched it with, and ``prinet predict`` (same blocks) gives the same CSV as ``prinet edge``.
The edge part runs one frame at a time, as a live edge does.

The server part also takes the ``empty`` flag: a model with ``ModelConfig.empty_fallback`` adds its residual
only where the depth view held no point (a version-1 request carries no flag and goes in as not empty).

Shapes: z (B, k); y_img (B, 3); box (B, 2) = bbox[:, 4:6] of eq. (6); empty (B,) bool; positions, sigma (B, 3) m;
probs (B, C) in the order of ``ModelConfig.classes``
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from prinet.config import from_dict
from prinet.models import Batch, LocalizationModel
from prinet.models.crop_class import CropClassifier
from prinet.models.network import Latent
from prinet.models.registry import variant
from prinet.preprocess.cache import FORMAT as CACHE_FORMAT
from prinet.preprocess.cache import MANIFEST, CacheConfig
from prinet.preprocess.cache import VERSION as CACHE_VERSION
from prinet.storage import read_versioned_json
from prinet.train.checkpoint import BEST, LoadedModel, load_model
from prinet.train.crop_class import run_crop_classifier
from prinet.train.evaluate import answers_by_type
from prinet.train.records import read_run_record
from prinet.train.size_class import SizeClassifier, run_size_classifier, unpublished
from prinet.train.targets import TargetSpace
from prinet.train.typed_box import TypedBox, run_typed_box
from prinet.train.uncertainty import SigmaTable, run_sigma_table

Engine = Literal["torch", "onnx"]
ENGINES = ("torch", "onnx")
PAD_ROWS = 64
EDGE_ONNX, SERVER_ONNX = "edge.onnx", "server.onnx"


def bbox_from_centre(box: Tensor) -> Tensor:
    """A (B, 8) box vector holding only the centre ``(u_c, v_c)``: all :meth:`TargetSpace.decode` reads of it
    (the wire carries just the centre). Shapes: (B, 2) -> (B, 8)."""
    zeros = box.new_zeros(box.shape[0], 4)
    return torch.cat([zeros, box, zeros[:, :2]], dim=1)  # (B, 8)


class EdgePart(nn.Module):
    """``encode`` of a model as a module of plain tensors (its ``input_fields``, in order) -> ``(z, y_img)``.

    ``y_img`` is the base estimate the server's residual is added to (``Latent.base``): y^c, or the gated
    mix of y^c and y^l for ``prinet_gated``."""

    def __init__(self, model: LocalizationModel) -> None:
        super().__init__()
        self.model = model
        self.fields = model.input_fields

    def forward(self, *inputs: Tensor) -> tuple[Tensor, Tensor]:
        latent = self.model.encode(Batch(**dict(zip(self.fields, inputs))))
        return latent.z, latent.base


class ServerPart(nn.Module):
    """``regress`` then the target space's ``decode``: ``(z, y_img, box, empty) -> position`` (LiDAR frame, m);
    with a class head ``-> (position, class probabilities)``, the outputs :attr:`outputs` names.
    Shapes: -> pos (B, 3); probs (B, C)."""

    def __init__(self, model: LocalizationModel, target_space: TargetSpace) -> None:
        super().__init__()
        self.model = model
        self.target_space = target_space
        self.outputs = ("pos",) if model.class_head is None else ("pos", "probs")

    def forward(self, z: Tensor, y_img: Tensor, box: Tensor, empty: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        latent = Latent(z, y_img, seen=~empty)
        y = self.model.regress(latent)  # (B, 3) in the target space
        pos = self.target_space.decode(y, bbox_from_centre(box))  # (B, 3) metres
        if self.model.class_head is None:
            return pos
        return pos, torch.softmax(self.model.classify(latent), dim=1)  # (B, C), classify reads z only


@dataclass(frozen=True)
class Deployment:
    """What the edge and the server take from a run: its best model, the cache config it was trained on
    (``cache_config`` is ``None`` when that cache's manifest is gone; the server does not need it) and where
    that cache now is (``cache``, default the path the run recorded), for its per-frame sigma table."""

    run: Path
    loaded: LoadedModel
    cache_config: CacheConfig | None
    cache: str | Path | None = None

    @cached_property
    def sigma(self) -> SigmaTable:
        """The run's sigma table, read (or calibrated) on first use: only the server part needs it."""
        return run_sigma_table(self.run, self.cache)

    @cached_property
    def size_classifier(self) -> SizeClassifier | None:
        """The run's size classifier (read, or fitted on its training flights, on first use), what the client
        decides a flight's class with where its frames' depth was measured; ``None`` for a run without
        classes, or whose classes have no published size (the class head decides alone)."""
        if not self.classes or unpublished(self.classes):
            return None
        return run_size_classifier(self.run, self.classes, self.cache)

    @cached_property
    def crop_classifier(self) -> CropClassifier | None:
        """The run's crop classifier (``RUN/crop_classifier.pt``), which the edge runs beside the encoder;
        ``None`` for a run without classes or without one."""
        return run_crop_classifier(self.run, self.classes) if self.classes else None

    @cached_property
    def typed_box(self) -> TypedBox | None:
        """The run's box line per type (read, or fitted on its training and validation flights, on first use):
        how the client answers a frame whose depth view is empty, by the class its flight decided; ``None``
        where the run does not answer so (:func:`prinet.train.evaluate.answers_by_type`)."""
        if not answers_by_type(self.loaded):
            return None
        return run_typed_box(self.run, self.classes, self.cache)

    @property
    def k(self) -> int:
        return int(self.loaded.model.latent_dim)

    @property
    def input_fields(self) -> tuple[str, ...]:
        return self.loaded.model.input_fields

    @property
    def classes(self) -> tuple[int, ...]:
        """The class ids of the class head's outputs, in order (``()``: no class head)."""
        return tuple(self.loaded.config.classes)


def load_deployment(run: str | Path, cache: str | Path | None = None) -> Deployment:
    """The :class:`Deployment` of run directory ``run`` (``cache``: where its training cache's manifest now is,
    default the path the run recorded)."""
    run = Path(run)
    record = read_run_record(run)
    loaded = load_model(run / BEST)
    if not variant(loaded.name).reads_image:  # no image branch, so no y_img to send
        raise ValueError(
            f"--run {run}: model {loaded.name!r} has no image branch (no y_img); the v1 wire format "
            "carries y_img, deploy a model with one (prinet, image_only, simple_concat, ...)"
        )
    manifest = Path(cache if cache is not None else record.data.cache) / MANIFEST
    config = None
    if manifest.is_file():
        data = read_versioned_json(manifest, CACHE_FORMAT, CACHE_VERSION)
        config = from_dict(CacheConfig, data["config"], str(manifest))
    return Deployment(run, loaded, config, cache)


class TorchEdge:
    """The edge part on PyTorch: one ``Batch`` of B frames -> ``(z (B, k), y_img (B, 3))`` float32."""

    def __init__(self, deployment: Deployment) -> None:
        self.part = EdgePart(deployment.loaded.model).eval()

    def __call__(self, batch: Batch) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            z, y_img = self.part(*(getattr(batch, name) for name in self.part.fields))
        return z.numpy(), y_img.numpy()


class TorchServer:
    """The server part on PyTorch, in :data:`PAD_ROWS`-row blocks (see the module docstring)."""

    def __init__(self, deployment: Deployment) -> None:
        self.part = ServerPart(deployment.loaded.model, deployment.loaded.target_space).eval()
        self.deployment = deployment

    def _block(self, z: np.ndarray, y_img: np.ndarray, box: np.ndarray, empty: np.ndarray) -> tuple:
        with torch.inference_mode():
            out = self.part(*(torch.from_numpy(a) for a in (z, y_img, box, empty)))
        return tuple(o.numpy() for o in (out if isinstance(out, tuple) else (out,)))

    def __call__(self, z: np.ndarray, y_img: np.ndarray, box: np.ndarray, empty=None) -> np.ndarray:
        """Positions (B, 3); ``empty`` (B,) bool, default none."""
        return run_in_blocks(self._block, z, y_img, box, empty)[0]

    def locate(self, z, y_img, box, empty) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Positions (B, 3), their sigma (B, 3) and the class probabilities (B, C) in the order of
        ``deployment.classes`` (``None`` for a run without a class head); ``empty`` (B,): the frames without a
        LiDAR point."""
        pos, *probs = run_in_blocks(self._block, z, y_img, box, empty)
        return pos, self.deployment.sigma(pos, empty), probs[0] if probs else None


def run_in_blocks(block, z: np.ndarray, y_img: np.ndarray, box: np.ndarray, empty=None) -> tuple:
    """``block(z, y_img, box, empty)`` (a tuple of (PAD_ROWS, ...) arrays) over :data:`PAD_ROWS`-row
    zero-padded chunks of the rows (``empty`` (B,) bool, default none); returns its outputs for the B rows,
    float32 (one block runs even for B = 0, for the outputs' shapes)."""
    n = len(z)
    empty = np.zeros(n, bool) if empty is None else np.asarray(empty, bool).reshape(n)
    arrays = (z, y_img, box, empty)
    outs: list[np.ndarray] = []
    for start in range(0, max(n, 1), PAD_ROWS):
        rows = slice(start, min(start + PAD_ROWS, n))
        m = rows.stop - rows.start
        padded = [np.zeros((PAD_ROWS, *a.shape[1:]), np.float32 if a.dtype != bool else bool) for a in arrays]
        for p, a in zip(padded, arrays):
            p[:m] = a[rows]
        got = block(*padded)
        if not outs:
            outs = [np.empty((n, *g.shape[1:]), np.float32) for g in got]
        for o, g in zip(outs, got):
            o[rows] = g[:m]
    return tuple(outs)


def onnx_session(path: Path):
    """An ONNX Runtime CPU session of ``path`` (a missing file names ``prinet export``)."""
    import onnxruntime as ort

    if not path.is_file():
        raise ValueError(
            f"{path}: no ONNX graph (write it with `prinet export --run RUN --out {path.parent}`)"
        )
    options = ort.SessionOptions()
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class OnnxEdge:
    """The edge part on ONNX Runtime (``DIR/edge.onnx`` written by ``prinet export``)."""

    def __init__(self, deployment: Deployment, onnx_dir: str | Path) -> None:
        self.session = onnx_session(Path(onnx_dir) / EDGE_ONNX)
        self.fields = deployment.input_fields

    def __call__(self, batch: Batch) -> tuple[np.ndarray, np.ndarray]:
        feeds = {name: getattr(batch, name).numpy() for name in self.fields}
        z, y_img = self.session.run(["z", "y_img"], feeds)
        return z, y_img


class OnnxServer:
    """The server part on ONNX Runtime (``DIR/server.onnx``), in :data:`PAD_ROWS`-row blocks; a graph whose
    outputs do not match the run's class head (``probs`` exactly when it has one) is refused."""

    def __init__(self, deployment: Deployment, onnx_dir: str | Path) -> None:
        path = Path(onnx_dir) / SERVER_ONNX
        self.session = onnx_session(path)
        self.deployment = deployment
        self.inputs = {i.name for i in self.session.get_inputs()}  # the exporter drops inputs a graph ignores
        self.outputs = [o.name for o in self.session.get_outputs()]
        want = ["pos", "probs"] if deployment.classes else ["pos"]
        if self.outputs != want:
            raise ValueError(
                f"{path}: outputs {self.outputs}, run {deployment.run} (classes {list(deployment.classes)}) "
                f"needs {want}; export it again (`prinet export --run {deployment.run} --out {path.parent}`)"
            )

    def _block(self, z: np.ndarray, y_img: np.ndarray, box: np.ndarray, empty: np.ndarray) -> tuple:
        feeds = {"z": z, "y_img": y_img, "box": box, "empty": empty}
        return tuple(self.session.run(self.outputs, {k: v for k, v in feeds.items() if k in self.inputs}))

    __call__ = TorchServer.__call__

    locate = TorchServer.locate


def edge_engine(deployment: Deployment, engine: Engine = "torch", onnx_dir: str | Path | None = None):
    """The edge part on ``engine`` (``onnx_dir`` default ``RUN/onnx``)."""
    if engine == "torch":
        return TorchEdge(deployment)
    return OnnxEdge(deployment, onnx_dir or deployment.run / "onnx")


def server_engine(deployment: Deployment, engine: Engine = "torch", onnx_dir: str | Path | None = None):
    """The server part on ``engine`` (``onnx_dir`` default ``RUN/onnx``), its sigma table resolved now: a run
    that cannot be calibrated fails here, before serving, not at its first request."""
    server = (
        TorchServer(deployment)
        if engine == "torch"
        else OnnxServer(deployment, onnx_dir or deployment.run / "onnx")
    )
    _ = deployment.sigma
    return server
