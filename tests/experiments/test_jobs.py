"""Experiments as jobs: the plan file, one run per task in separate processes, the claim, the gathering step."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from prinet.cli import main
from prinet.experiments.jobs import read_plan, run_task
from prinet.experiments.store import RunBusy

#: the tiny settings of tests/experiments/conftest.py on the command line
TINY = ("--seeds", "1", "--max-steps", "2", "--no-progress")
ROOT = Path(__file__).resolve().parents[2]


def plan_of(tmp_path: Path, exp_cache, name: str = "fusion") -> tuple[Path, Path]:
    out, plan = tmp_path / "exp", tmp_path / "plan.json"
    argv = ["experiment", name, "--out", str(out), "--cache", str(exp_cache), "--plan-out", str(plan), *TINY]
    assert main(argv) == 0
    return out, plan


def task(plan: Path, index: int) -> subprocess.Popen:
    """``prinet experiment run --plan PLAN --index I`` as a process of its own (a session, killed as a group)."""
    code = f"import sys; from prinet.cli import main; sys.exit(main({['experiment', 'run', '--plan', str(plan), '--index', str(index)]!r}))"
    # the parent's torch thread count: a CPU reduction's order, so its last bits, depends on it (one thread in
    # the reference under xdist against two in a fresh process moved a loss 2e-5 relative)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": str(torch.get_num_threads())}
    return subprocess.Popen(
        [sys.executable, "-c", code],
        env=env,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )


def wait(proc: subprocess.Popen, timeout_s: float = 300) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return proc.returncode, out.decode(errors="replace")


def test_the_plan_lists_each_run_once_with_what_it_needs(exp_cache, tmp_path, capsys):
    _, path = plan_of(tmp_path, exp_cache)
    printed = capsys.readouterr().out
    plan = read_plan(path)
    by_model = {t.spec.model: t for t in plan.tasks}
    assert sorted(by_model) == [
        "depth_only",
        "image_only",
        "prinet",
        "simple_concat",
    ]  # Fig. 3's four, seed 0
    stage1 = {by_model["image_only"].index, by_model["depth_only"].index}
    for fusion in ("prinet", "simple_concat"):
        assert set(by_model[fusion].needs) == stage1 and by_model[fusion].wave == 1
    assert by_model["image_only"].wave == by_model["depth_only"].wave == 0
    assert all(t.evaluations for t in plan.tasks)  # each task evaluates what the experiment reads
    assert "wave 0: tasks 0,1" in printed and "wave 1: tasks 2,3" in printed
    assert not list((plan.out / "runs").glob("*/summary.json"))  # nothing trained


def test_tasks_as_processes_two_at_a_time_give_the_one_process_numbers(exp_cache, tmp_path):
    out, path = plan_of(tmp_path, exp_cache)
    plan = read_plan(path)
    with pytest.raises(ValueError, match="needs unfinished runs"):  # a wave-1 task before its wave
        run_task(plan, next(t.index for t in plan.tasks if t.wave == 1))
    rng = random.Random(0)
    for wave in sorted({t.wave for t in plan.tasks}):
        indices = [t.index for t in plan.tasks if t.wave == wave]
        rng.shuffle(indices)
        for pair in (indices[i : i + 2] for i in range(0, len(indices), 2)):
            procs = [task(path, i) for i in pair]
            for proc in procs:
                rc, log = wait(proc)
                assert rc == 0, log
    argv = ["experiment", "fusion", "--out", str(out), "--cache", str(exp_cache), "--gather", *TINY]
    assert main(argv) == 0
    ref = tmp_path / "ref"
    assert main(["experiment", "fusion", "--out", str(ref), "--cache", str(exp_cache), *TINY]) == 0
    ours, theirs = (json.loads((d / "fusion" / "metrics.json").read_text()) for d in (out, ref))
    for name, entry in theirs["models"].items():
        for axis in ("x", "y", "z", "mean"):
            assert ours["models"][name][axis]["values"] == pytest.approx(entry[axis]["values"], rel=1e-6)
    assert (out / "report.md").is_file() and (out / "fusion" / "summary.md").is_file()


def test_gathering_trains_nothing_and_names_what_is_missing(exp_cache, tmp_path, capsys):
    out, path = plan_of(tmp_path, exp_cache)
    capsys.readouterr()
    argv = ["experiment", "fusion", "--out", str(out), "--cache", str(exp_cache), "--gather", *TINY]
    assert main(argv) == 1
    printed = capsys.readouterr().out
    plan = read_plan(path)
    assert "not gathered: fusion (4 runs unfinished" in printed
    assert all(t.key in printed for t in plan.tasks)
    assert not list((out / "runs").glob("*/summary.json")) and not (out / "fusion" / "metrics.json").exists()
    assert "not measured" in (out / "report.md").read_text()


def test_a_claimed_run_is_refused_and_its_killed_holder_frees_it(exp_cache, tmp_path):
    _, path = plan_of(tmp_path, exp_cache)
    plan = read_plan(path)
    first = plan.tasks[0]
    hold = (
        "import time; from prinet.experiments.jobs import read_plan; "
        f"p = read_plan({str(path)!r}); s = p.store()\n"
        f"with s.claim(p.tasks[0].spec):\n    print('held', flush=True); time.sleep(120)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    holder = subprocess.Popen(
        [sys.executable, "-c", hold], env=env, start_new_session=True, stdout=subprocess.PIPE
    )
    try:
        assert holder.stdout.readline().strip() == b"held"
        with pytest.raises(RunBusy, match=f"pid {holder.pid} on"):
            run_task(plan, first.index)
        assert not plan.store().finished(first.spec)
    finally:
        os.killpg(holder.pid, signal.SIGKILL)  # a task killed half-way: the kernel drops its claim
        holder.wait(timeout=30)
    store = plan.store()
    run_task(plan, first.index)
    assert store.finished(first.spec)
    again = plan.store()
    t0 = time.perf_counter()
    run_task(plan, first.index)  # a finished run is never trained again
    assert again.trained == [] and time.perf_counter() - t0 < 60


def test_a_bad_plan_is_one_error_naming_it(exp_cache, tmp_path):
    _, path = plan_of(tmp_path, exp_cache)
    data = json.loads(path.read_text())
    data["tasks"][0]["key"] = "prinet-k32-seed0-sequence-00000000"
    stale = tmp_path / "stale.json"
    stale.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="write the plan again"):
        run_task(read_plan(stale), 0)
    with pytest.raises(ValueError, match="the plan has tasks 0..3"):
        run_task(read_plan(path), 4)
    del data["tasks"][1]["spec"]
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=f"{broken}: not a valid experiment plan"):
        read_plan(broken)
    other = tmp_path / "other.json"
    other.write_text("{}")
    with pytest.raises(ValueError, match="expected format 'prinet-experiment-plan'"):
        read_plan(other)
