"""SIGINT and SIGTERM stop every long command the same way, tested on real `prinet` subprocesses: exit 130 or
143, one line saying what was kept and how to continue, no partial files, no process left behind, and the
same command continues from what was kept."""

import dataclasses
import json
import signal

import pytest
import torch
import yaml

from prinet.cli import main
from prinet.config import to_dict
from prinet.preprocess.cache import Cache
from prinet.profiles import cache_profile
from tests.fixtures.cli import interrupt
from tests.fixtures.synthetic_cache import make_synthetic_cache


def check_stopped(stopped, command: str, signum: int, kept: str) -> None:
    name = signal.Signals(signum).name
    assert stopped.code == 128 + signum, stopped.stderr[-2000:]
    assert "Traceback" not in stopped.stderr, stopped.stderr[-3000:]
    assert stopped.last_line.startswith(f"prinet {command}: stopped by {name}; "), stopped.last_line
    assert kept in stopped.last_line, stopped.last_line
    assert stopped.stderr.count(f"prinet {command}:") == 1
    assert not stopped.left_behind


TRAIN = (
    "--model",
    "depth_only",
    "--folds",
    "2",
    "--batch-size",
    "4",
    "--patience",
    "100000",
    "--no-progress",
)


@pytest.mark.parametrize(
    "signum, resume", [(signal.SIGTERM, True), (signal.SIGINT, False)], ids=["SIGTERM", "SIGINT"]
)  # resumed once: how the run stopped does not change what resuming it does
def test_train_stops_keeps_last_checkpoint_and_resumes(signum, resume, syn_cache, tmp_path):
    run = tmp_path / "run"
    argv = ["train", "--cache", str(syn_cache), "--out", str(run), *TRAIN]
    stopped = interrupt(
        [*argv, "--max-steps", "-1", "--max-epochs", "100000"],
        tmp_path,
        lambda _: (run / "last.ckpt").is_file(),
        signum,
    )
    check_stopped(stopped, "train", signum, f"kept {run / 'last.ckpt'}")
    assert "with --resume continue from it" in stopped.last_line and not (run / "summary.json").exists()
    if not resume:
        return
    step = torch.load(run / "last.ckpt", weights_only=True)["global_step"]
    assert main([*argv, "--resume", "--max-steps", str(step + 2), "--max-epochs", "100000"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["resumed"] and summary["global_step"] == step + 2


def test_preprocess_ctrl_c_keeps_finished_shards_and_resumes(sim_data, tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump(to_dict(dataclasses.replace(cache_profile("quick"), shard_size=2))))
    out = tmp_path / "out"
    argv = [
        "preprocess",
        "--data",
        str(sim_data),
        "--out",
        str(out),
        "--config",
        str(config),
        "--no-progress",
    ]
    stopped = interrupt(
        [*argv, "--workers", "2"],
        tmp_path,
        lambda _: any(out.glob("shards/*/meta.json")),
        signal.SIGINT,
        group=True,
    )  # Ctrl-C in a terminal reaches the workers too
    check_stopped(stopped, "preprocess", signal.SIGINT, "finished shards are kept in")
    done = {p: p.stat().st_mtime_ns for p in out.glob("shards/*/meta.json")}
    assert not (out / "manifest.json").exists() and not list(out.glob("shards/.tmp-*")) and done
    assert main([*argv, "--workers", "1"]) == 0
    assert {p: p.stat().st_mtime_ns for p in done} == done  # reused, not rebuilt
    counts = Cache(out).manifest["counts"]
    assert counts["samples"] + sum(counts["skipped"].values()) == counts["paired_frames"] > 2 * len(done)


def test_simulate_sigterm_leaves_no_partial_sequence(scenario, tmp_path):
    out = tmp_path / "out"
    argv = ["simulate", "--scenario", str(scenario), "--out", str(out), "--workers", "1", "--no-progress"]
    stopped = interrupt(
        argv, tmp_path, lambda _: (out / "train" / ".seq0001.partial").is_dir(), signal.SIGTERM
    )
    check_stopped(stopped, "simulate", signal.SIGTERM, "--overwrite writes them again")
    assert not list((out / "train").glob(".*.partial")) and not (out / "simulation.yaml").exists()


def test_evaluate_sigterm_writes_nothing(syn_run, tmp_path):
    # the run's sequences with more samples each, evaluated one by one: long enough to be stopped midway
    cache = make_synthetic_cache(tmp_path / "cache", n_sequences=3, per_sequence=150, seed=1)
    result = tmp_path / "e.json"
    argv = [
        "evaluate",
        "--run",
        str(syn_run),
        "--cache",
        str(cache),
        "--out",
        str(result),
        "--batch-size",
        "1",
    ]
    stopped = interrupt(argv, tmp_path, lambda err: "evaluate depth_only" in err, signal.SIGTERM)
    check_stopped(stopped, "evaluate", signal.SIGTERM, "nothing was written; run the same command again")
    assert not result.exists()


def test_demo_ctrl_c_keeps_finished_steps(tmp_path):
    out = tmp_path / "demo"
    argv = [
        "demo",
        "--out",
        str(out),
        "--sequences",
        "7",
        "--duration",
        "1",
        "--max-steps",
        "2",
        "--workers",
        "1",
    ]
    stopped = interrupt(
        [*argv, "--no-progress"],
        tmp_path,
        lambda _: (out / "data" / "train" / ".seq0002.partial").is_dir(),
        signal.SIGINT,
        group=True,
    )
    check_stopped(stopped, "demo", signal.SIGINT, f"finished steps are kept in {out}")
    assert (out / "data" / "train" / "seq0001").is_dir() and not list(
        (out / "data" / "train").glob(".*.partial")
    )


def test_a_sigterm_lightning_swallowed_still_stops_the_run():
    """Lightning turns a SIGTERM its own handler saw first into SIGTERMException (exit 0): that is a stop too."""
    from types import SimpleNamespace

    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from prinet.interrupt import Interrupted
    from prinet.train.trainer import sigterm_not_swallowed

    with pytest.raises(Interrupted) as info, sigterm_not_swallowed(SimpleNamespace(received_sigterm=False)):
        raise SIGTERMException
    assert info.value.exit_code == 143
    with pytest.raises(Interrupted), sigterm_not_swallowed(SimpleNamespace(received_sigterm=True)):
        pass  # fit returned, but the signal was noted
    with sigterm_not_swallowed(SimpleNamespace(received_sigterm=False)):
        pass  # a normal end stays one
