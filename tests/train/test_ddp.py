"""Two DDP processes on CPU (gloo): disjoint training data per rank, identical results on both."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from prinet.config import from_dict
from prinet.data.splits import RunSplit
from prinet.preprocess.cache import Cache
from prinet.train.data import part_indices

SCRIPT = Path(__file__).with_name("ddp_script.py")
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_two_ranks_see_disjoint_data_and_agree(tiny_cache, tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)])}
    for key in ("LOCAL_RANK", "RANK", "NODE_RANK", "WORLD_SIZE", "MASTER_PORT"):
        env.pop(key, None)
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(tiny_cache), str(run)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["world"] for r in ranks] == [2, 2]
    cache = Cache(tiny_cache)
    config = json.loads((run / "config.json").read_text())
    train_idx = part_indices(cache, from_dict(RunSplit, config["split"]), "train")
    every = {tuple(round(v, 4) for v in t) for t in cache.target[train_idx].tolist()}
    for epoch in ("0", "1"):
        a, b = ({tuple(round(v, 4) for v in t) for t in r["seen"][epoch]} for r in ranks)
        assert len(a) == len(b) == len(train_idx) // 2  # an equal share each
        assert not a & b and a | b <= every  # disjoint, and only training samples
    assert ranks[0]["params_sha"] == ranks[1]["params_sha"]  # gradients were all-reduced
    assert ranks[0]["val_loss"] == ranks[1]["val_loss"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["global_step"] == 2 * (len(train_idx) // 2 // 4)  # steps per rank, 2 epochs
    assert config["hardware"]["strategy"] == "ddp" and config["hardware"]["devices"] == "2"
