"""`prinet train` given bad input: one line naming the option, key or file, before Lightning starts anything
or any file of the run is written (the host is made CPU-only, and fitting would fail the test)."""

import shutil

import lightning.pytorch as pl
import pytest
import torch

from prinet.cli import main
from prinet.train.hardware import LAUNCHER_ENV
from tests.fixtures.cli import Case, check_case

RUN = ("run",)
NOTHING = ("run/config.json", "run/normalisation.json", "run/last.ckpt")
ARGS = (
    "train",
    "--cache",
    "{syn_cache}",
    "--model",
    "depth_only",
    "--out",
    "{tmp}/run",
    "--folds",
    "2",
    "--batch-size",
    "4",
    "--max-steps",
    "2",
    "--no-progress",
)  # the options the session's syn_run was trained with


def config_file(text: str):
    def prepare(tmp, ctx):
        (tmp / "t.yaml").write_text(text)

    return prepare


def truncated_cache(tmp, ctx):
    shutil.copytree(ctx["syn_cache"], tmp / "cache")
    left = next((tmp / "cache" / "shards").glob("*/left.npy"))
    left.write_bytes(left.read_bytes()[:500])


def out_is_file(tmp, ctx):
    (tmp / "run").write_text("x")


CASES = [
    Case("devices 99 on cpu", (*ARGS, "--devices", "99"), 1, "--devices 99: this machine has", RUN),
    Case("devices ids on cpu", (*ARGS, "--devices", "0,1"), 1, "--devices 0,1: device ids are for GPUs", RUN),
    Case("devices text", (*ARGS, "--devices", "many"), 1, "--devices 'many': expected a count", RUN),
    Case("gpu without one", (*ARGS, "--accelerator", "gpu"), 1, "--accelerator gpu: no GPU is visible", RUN),
    Case(
        "cuda device 3",
        (*ARGS, "--accelerator", "cuda", "--devices", "3"),
        1,
        "--accelerator cuda: no GPU",
        RUN,
    ),
    Case(
        "bogus accelerator", (*ARGS, "--accelerator", "tpu9"), 1, "--accelerator 'tpu9': expected one of", RUN
    ),
    Case(
        "two nodes, no launcher",
        (*ARGS, "--num-nodes", "2"),
        1,
        "--num-nodes 2: several nodes need a launcher",
        RUN,
    ),
    Case("zero nodes", (*ARGS, "--num-nodes", "0"), 2, "argument --num-nodes: expected an integer >= 1", RUN),
    Case(
        "bogus strategy",
        (*ARGS, "--strategy", "ddpp"),
        1,
        "--strategy 'ddpp': unknown (known: auto, ddp,",
        RUN,
    ),
    Case(
        "fsdp on cpu",
        (*ARGS, "--strategy", "fsdp"),
        1,
        "Lightning refuses them (The strategy `fsdp` requires a GPU",
        NOTHING,
    ),
    Case(
        "bogus precision",
        (*ARGS, "--precision", "8-true"),
        1,
        "--precision '8-true': expected one of 32-true",
        RUN,
    ),
    Case(
        "beta nan", (*ARGS, "--beta", "nan"), 2, "argument --beta: expected a finite number, found 'nan'", RUN
    ),
    Case("lr inf", (*ARGS, "--lr-new", "inf"), 2, "argument --lr-new: expected a finite number", RUN),
    Case(
        "max-steps 0", (*ARGS, "--max-steps", "0"), 2, "argument --max-steps: expected -1 (no limit) or", RUN
    ),
    Case(
        "batch-size 0",
        (*ARGS, "--batch-size", "0"),
        2,
        "argument --batch-size: expected an integer >= 1",
        RUN,
    ),
    Case("num-workers -1", (*ARGS, "--num-workers", "-1"), 2, "argument --num-workers", RUN),
    Case("num-workers 99", (*ARGS, "--num-workers", "99"), 1, "--num-workers 99: this machine has", RUN),
    Case(
        "config beta .nan",
        (*ARGS, "--config", "{tmp}/t.yaml"),
        1,
        "t.yaml: top level: TrainConfig.beta: expected a finite number, found nan",
        RUN,
        config_file("beta: .nan\n"),
    ),
    Case(
        "config malformed",
        (*ARGS, "--config", "{tmp}/t.yaml"),
        1,
        "t.yaml: not valid YAML (",
        RUN,
        config_file("a: [\n"),
    ),
    Case(
        "truncated cache field",
        ("train", "--cache", "{tmp}/cache", "--model", "depth_only", "--out", "{tmp}/run", "--folds", "2"),
        1,
        "field left: truncated: 500 bytes",
        RUN,
        truncated_cache,
    ),
    Case("out is a file", ARGS, 1, "run: exists and is not a directory", (), out_is_file),
    Case(
        "cv 50 on 3 flights",
        (*ARGS[:7], "--cv", "50"),
        1,
        "a test split plus 50 folds needs at least 51",
        RUN,
    ),
    Case(
        "two stages, 50 folds",
        (
            "train",
            "--cache",
            "{syn_cache}",
            "--model",
            "prinet",
            "--out",
            "{tmp}/run",
            "--stages",
            "auto",
            "--folds",
            "50",
        ),
        1,
        "a test split plus 50 folds needs at least 51",
        RUN,
    ),
]


@pytest.fixture
def cpu_only_host(monkeypatch):
    """No GPU, no multi-node launcher, and no fit: a case that got as far as training fails."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    for key in LAUNCHER_ENV:
        monkeypatch.delenv(key, raising=False)

    def no_fit(*args, **kwargs):
        raise AssertionError("Trainer.fit was reached")

    monkeypatch.setattr(pl.Trainer, "fit", no_fit)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_train(case, syn_cache, tmp_path, capsys, cpu_only_host):
    check_case(case, tmp_path, capsys, syn_cache=syn_cache)


def test_resume_without_last_checkpoint_is_an_error(syn_cache, syn_run, tmp_path, capsys, cpu_only_host):
    run = tmp_path / "run"
    shutil.copytree(syn_run, run)
    (run / "last.ckpt").unlink()
    (run / "summary.json").unlink()
    best = (run / "best.ckpt").read_bytes()
    case = Case("resume, last.ckpt gone", (*ARGS, "--resume"), 1, "last.ckpt is missing but best.ckpt exists")
    check_case(case, tmp_path, capsys, syn_cache=syn_cache)
    assert (run / "best.ckpt").read_bytes() == best and not (run / "summary.json").exists()


def test_finished_run_asked_for_more_steps_says_so(syn_cache, syn_run, tmp_path, capsys, cpu_only_host):
    run = tmp_path / "run"
    shutil.copytree(syn_run, run)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    argv = [a.format(tmp=tmp_path, syn_cache=syn_cache) for a in ARGS]
    more = [*argv[: argv.index("--max-steps") + 1], "50", *argv[argv.index("--max-steps") + 2 :], "--resume"]
    case = Case(
        "finished, more steps",
        tuple(more),
        1,
        "already finished; --max-steps 50 (it ended at max_steps 2) asks for more training",
    )
    check_case(case, tmp_path, capsys)
    assert main([*argv, "--resume"]) == 0  # the same budget: reused as it is
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
