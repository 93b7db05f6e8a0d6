"""ONNX graphs of a run's edge part (model inputs -> ``z``, ``y_img``) and server part (``z``, ``y_img``, ``box``
-> position ``pos``, and for a run with a class head its class probabilities ``probs``), checked against PyTorch
before they are kept.

Both graphs take a dynamic batch axis. The check runs each graph through ONNX Runtime on a random batch
(:func:`prinet.models.batch.example_batch`, another seed and size than the trace) and refuses graphs whose
outputs differ from PyTorch's by more than ``atol`` (1e-4: positions in metres, latents of order 1). The random batch is
far from training data, where the depth branch's standardised channel means (``geo_stats``) and its prior's line
scale float rounding: the benchmark's PRI-Net differs by 3.1e-6, the test suite's tiny run (4 short flights) by 4.7e-5.
Files are written to temporary names and renamed.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from prinet.deploy.engine import EDGE_ONNX, SERVER_ONNX, Deployment, EdgePart, ServerPart, onnx_session
from prinet.models.batch import example_batch
from prinet.storage import commit, temporary_path, write_json

log = logging.getLogger(__name__)
OPSET = 17
EXPORT_JSON = "export.json"


def _export(module: torch.nn.Module, inputs: tuple, names: list[str], outputs: list[str], path: Path) -> None:
    tmp = temporary_path(path)
    axes = {name: {0: "batch"} for name in names + outputs}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and tracer notes
        torch.onnx.export(
            module,
            inputs,
            str(tmp),
            input_names=names,
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=OPSET,
            dynamo=False,
        )
    commit(tmp, path)


def _max_diff(session, feeds: dict, expected: tuple) -> float:
    inputs = {i.name for i in session.get_inputs()}  # the exporter drops inputs a graph ignores
    got = session.run(None, {k: v.numpy() for k, v in feeds.items() if k in inputs})
    return max(float(np.abs(g - e.numpy()).max()) for g, e in zip(got, expected))


def export_onnx(deployment: Deployment, out: str | Path, atol: float = 1e-4) -> dict:
    """Write ``out/edge.onnx``, ``out/server.onnx`` and ``out/export.json`` (the parity numbers); returns them."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    loaded = deployment.loaded
    edge = EdgePart(loaded.model).eval()
    server = ServerPart(loaded.model, loaded.target_space).eval()
    fields = list(edge.fields)
    trace = example_batch(loaded.config, 2, seed=0, with_target=False)
    with torch.no_grad():
        z, y_img = edge(*(getattr(trace, f) for f in fields))
    _export(edge, tuple(getattr(trace, f) for f in fields), fields, ["z", "y_img"], out / EDGE_ONNX)
    trace_empty = torch.tensor([False, True])  # one of each, so that a graph that reads the flag keeps it
    _export(
        server,
        (z, y_img, trace.bbox[:, 4:6], trace_empty),
        ["z", "y_img", "box", "empty"],
        list(server.outputs),
        out / SERVER_ONNX,
    )

    check = example_batch(loaded.config, 5, seed=1, with_target=False)
    edge_feeds = {f: getattr(check, f) for f in fields}
    with torch.no_grad():
        z, y_img = edge(*edge_feeds.values())
        server_feeds = {
            "z": z,
            "y_img": y_img,
            "box": check.bbox[:, 4:6].contiguous(),
            "empty": torch.tensor([False, True, False, True, True]),
        }
        served = server(*server_feeds.values())  # pos, or (pos, probs) with a class head
    report = {
        "model": loaded.name,
        "k": deployment.k,
        "classes": list(deployment.classes),
        "opset": OPSET,
        "atol": atol,
        "edge_max_abs_diff": _max_diff(onnx_session(out / EDGE_ONNX), edge_feeds, (z, y_img)),
        "server_max_abs_diff": _max_diff(
            onnx_session(out / SERVER_ONNX), server_feeds, served if isinstance(served, tuple) else (served,)
        ),
    }
    worst = max(report["edge_max_abs_diff"], report["server_max_abs_diff"])
    if not worst <= atol:
        for name in (EDGE_ONNX, SERVER_ONNX):
            (out / name).unlink(missing_ok=True)
        raise ValueError(
            f"export: ONNX Runtime differs from PyTorch by {worst:.3g} (> {atol:g}); graphs removed"
        )
    write_json(out / EXPORT_JSON, report)
    return report
