"""`prinet evaluate` given bad input: one line naming the option or file; no result file written."""

import pytest
import torch

from tests.fixtures.cli import Case, check_case
from tests.fixtures.synthetic_cache import make_synthetic_cache


def paper_sized_cache(tmp, ctx):
    make_synthetic_cache(tmp / "paper", n_sequences=3, per_sequence=2, profile="paper")


def existing_out(tmp, ctx):
    (tmp / "e.json").write_text("{}")


ARGS = ("evaluate", "--run", "{syn_run}", "--out", "{tmp}/e.json", "--no-progress")
OUT = ("e.json",)
CASES = [
    Case(
        "device cuda without one",
        (*ARGS, "--device", "cuda"),
        1,
        "--device cuda: this machine has 0 CUDA GPU(s)",
        OUT,
    ),
    Case("device cuda:7", (*ARGS, "--device", "cuda:7"), 1, "--device cuda:7: this machine has 0", OUT),
    Case("device bogus", (*ARGS, "--device", "bogus"), 1, "--device 'bogus': not a device name", OUT),
    Case(
        "device meta", (*ARGS, "--device", "meta"), 1, "--device meta: prinet runs on cpu, cuda or mps", OUT
    ),
    Case(
        "batch-size 0",
        (*ARGS, "--batch-size", "0"),
        2,
        "argument --batch-size: expected an integer >= 1",
        OUT,
    ),
    Case(
        "mask-ratio 1.5",
        (*ARGS, "--mask-ratio", "1.5"),
        2,
        "argument --mask-ratio: expected a number in [0, 1]",
        OUT,
    ),
    Case(
        "mask-size -1", (*ARGS, "--mask-size", "-1"), 2, "argument --mask-size: expected a number >= 0", OUT
    ),
    Case(
        "mask-size nan",
        (*ARGS, "--mask-size", "nan"),
        2,
        "argument --mask-size: expected a finite number",
        OUT,
    ),
    Case("n-masks 0", (*ARGS, "--n-masks", "0"), 2, "argument --n-masks", OUT),
    Case(
        "range edges",
        (*ARGS, "--range-edges", "0,ten"),
        1,
        "--range-edges: expected comma-separated numbers",
        OUT,
    ),
    Case("missing run", ("evaluate", "--run", "{tmp}/nothing"), 1, "nothing: not a prinet run directory", ()),
    Case(
        "cache of other crop sizes",
        (*ARGS, "--cache", "{tmp}/paper"),
        1,
        "the cache holds crop_hw (224, 224), the model expects (64, 64)",
        OUT,
        paper_sized_cache,
    ),
    Case("out exists", ARGS, 1, "e.json: exists; pass --force to overwrite it", (), existing_out),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_evaluate(case, syn_run, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    check_case(case, tmp_path, capsys, syn_run=syn_run)
