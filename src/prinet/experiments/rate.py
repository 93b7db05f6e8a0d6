"""Beyond the paper: a rate-accuracy curve, test RMSE against the payload bytes per frame on the wire.

The rate varies with the latent width k (PRI-Net at k in {8, 16, 32, 64}, the ``splat`` experiment's runs,
shared), the IB weight beta (PRI-Net at the profile's k with beta at :data:`BETA_FACTORS` times the profile's)
and the payload dtype (``f32`` / ``f16`` / ``i8``, :mod:`prinet.deploy.codec`). Each test frame's latent goes
through the server path exactly as deployed: the edge part gives ``z`` and ``y_img``, :func:`~prinet.deploy.codec.
quantize` / :func:`~prinet.deploy.codec.dequantize` turn ``z`` into what the server receives, the server part
(:class:`~prinet.deploy.engine.TorchServer`) returns the position; the bytes are the length of the encoded
request message (:func:`~prinet.deploy.codec.encode_request`). With ``f32`` this equals ``prinet evaluate``
(tested).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prinet.experiments.runner import Context, Settings, fmt
from prinet.experiments.store import spec
from prinet.preprocess.dataset import NoiseConfig

NAME = "rate"
TITLE = "Rate-accuracy: test RMSE against payload bytes per frame"
K = (8, 16, 32, 64)
#: Betas beyond the profile's, as multiples of it, at the profile's k (factor 1 is the k sweep's run). One extra
#: beta, three decades up, is what the 2.5 h budget of ``all`` leaves (docs/experiments.md).
BETA_FACTORS = (1000.0,)
DTYPES = ("f32", "f16", "i8")
FIGURE = "rate.png"


def points(settings: Settings) -> list[tuple[str, object]]:
    """``(series, RunSpec)`` of every run on the curve, seed 0 (the sweeps' seed)."""
    from prinet.profiles import profile

    beta = profile(settings.profile).train.beta
    out = [("k sweep, profile beta", spec("prinet", 0, k)) for k in K]
    out += [(f"beta = {f * beta:g}", spec("prinet", 0, None, f * beta)) for f in BETA_FACTORS]
    return out


def needs(settings: Settings) -> list:
    return [(run, NoiseConfig()) for _, run in points(settings)]


def _payload(z: np.ndarray, dtype: str) -> tuple[bytes, str, float | None]:
    """What :func:`~prinet.deploy.codec.dequantize` takes for latent ``z`` sent as ``dtype``."""
    from prinet.deploy.codec import quantize

    data, scale = quantize(z, dtype)
    return data, dtype, scale


def payload_rmse(run: Path, cache: Path, batch_size: int = 64) -> dict:
    """Bytes per frame and test RMSE per payload dtype of ``run``'s test samples through the server path.

    Returns ``{dtype: {"bytes_per_frame", "rmse_m": {"x", "y", "z", "mean"}}}`` and ``"k"``.
    """
    from torch.utils.data import DataLoader

    from prinet.deploy.codec import dequantize, encode_request
    from prinet.deploy.engine import TorchEdge, TorchServer, load_deployment
    from prinet.preprocess.cache import Cache
    from prinet.preprocess.dataset import CacheDataset, collate_batches
    from prinet.train.data import part_indices
    from prinet.train.records import read_run_record

    deployment = load_deployment(run, cache)
    cache_obj = Cache(cache)
    indices = part_indices(cache_obj, read_run_record(run).split, "test")
    edge, server = TorchEdge(deployment), TorchServer(deployment)
    zs, ys, boxes = [], [], []
    loader = DataLoader(CacheDataset(cache_obj, indices), batch_size=batch_size, collate_fn=collate_batches)
    for batch in loader:
        z, y_img = edge(batch)
        zs.append(z)
        ys.append(y_img)
        boxes.append(batch.bbox[:, 4:6].numpy())
    z, y_img, box = (np.concatenate(a).astype(np.float32) for a in (zs, ys, boxes))
    empty = cache_obj.column("n_points")[indices] == 0  # the wire's flag: where the latent's residual applies
    target = cache_obj.target[indices].astype(np.float64)
    out: dict = {"k": int(deployment.k), "frames": int(len(indices))}
    for dtype in DTYPES:
        sent = [encode_request(i, 0.0, z[i], y_img[i], box[i], dtype, empty[i]) for i in range(len(z))]
        received = np.stack([dequantize(*_payload(z[i], dtype)) for i in range(len(z))])
        err = server(received.astype(np.float32), y_img, box, empty).astype(np.float64) - target
        rmse = {a: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, a in enumerate("xyz")}
        out[dtype] = {
            "bytes_per_frame": float(np.mean([len(m) for m in sent])),
            "rmse_m": rmse | {"mean": float(np.mean(list(rmse.values())))},
        }
    return out


def measure(ctx: Context) -> dict:
    series: dict[str, list] = {}
    first = None
    for name, run in points(ctx.settings):
        result = ctx.evaluate(run)  # trains it when needed; its baselines are the floor on the same samples
        first = first or result
        per_dtype = payload_rmse(ctx.store.path(run), ctx.store.config.cache)
        series.setdefault(name, []).append(
            {
                "k": per_dtype["k"],
                "beta": ctx.store.train_config(run).beta,
                "evaluate_rmse_mean_m": result.metrics["rmse_mean_m"],
            }
            | {d: per_dtype[d] for d in DTYPES}
        )
    baselines = {n: e["metrics"]["rmse_mean_m"] for n, e in (first.baselines or {}).items()}
    baselines["train_mean"] = first.baseline_train_mean["rmse_mean_m"]
    return {"experiment": NAME, "dtypes": list(DTYPES), "series": series, "baselines": baselines}


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_rate

    path = folder / FIGURE
    plot_rate(metrics, path, TITLE)
    return [path]


def summary(metrics: dict) -> str:
    lines = [
        f"# {TITLE}",
        "",
        "| series | k | beta | dtype | bytes/frame | mean RMSE [m] |",
        "|---|---|---|---|---|---|",
    ]
    for name, pts in metrics["series"].items():
        for p in pts:
            for d in metrics["dtypes"]:
                lines.append(
                    f"| {name} | {p['k']} | {p['beta']:g} | {d} | {p[d]['bytes_per_frame']:.1f} | "
                    f"{fmt(p[d]['rmse_m']['mean'], 4)} |"
                )
    b = metrics["baselines"]
    lines += [
        "",
        "Baselines (nothing on the wire): " + ", ".join(f"{n} {fmt(v)} m" for n, v in b.items()),
        "",
        f"![{TITLE}]({FIGURE})",
    ]
    return "\n".join(lines)
