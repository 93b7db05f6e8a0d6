"""``prinet experiment``: bad usage exits 2 with one line and writes nothing; --dry-run prints the plan."""

from __future__ import annotations

import pytest

from prinet.cli import main
from tests.fixtures.cli import Case, check_case

CASES = [
    Case(
        "unknown experiment", ("experiment", "nope", "--out", "{tmp}/x"), 2, "invalid choice: 'nope'", ("x",)
    ),
    Case(
        "zero seeds",
        ("experiment", "fusion", "--out", "{tmp}/x", "--seeds", "0"),
        2,
        "--seeds: expected an integer >= 1",
        ("x",),
    ),
    Case(
        "zero steps",
        ("experiment", "fusion", "--out", "{tmp}/x", "--max-steps", "0"),
        2,
        "--max-steps: expected -1",
        ("x",),
    ),
    Case(
        "unknown profile",
        ("experiment", "fusion", "--out", "{tmp}/x", "--profile", "gpu"),
        2,
        "invalid choice: 'gpu'",
        ("x",),
    ),
    Case("no --out", ("experiment", "fusion"), 2, "the following arguments are required: --out"),
    Case(
        "paper without a cache",
        ("experiment", "fusion", "--out", "{tmp}/x", "--profile", "paper"),
        2,
        "--profile paper needs --cache",
        ("x",),
    ),
    Case("run without a plan", ("experiment", "run", "--index", "0"), 2, "run needs --plan FILE"),
    Case(
        "a plan without run",
        ("experiment", "fusion", "--out", "{tmp}/x", "--plan", "{tmp}/p.json", "--index", "0"),
        2,
        "--plan and --index belong to `prinet experiment run`",
        ("x",),
    ),
    Case(
        "two modes",
        ("experiment", "fusion", "--out", "{tmp}/x", "--dry-run", "--gather"),
        2,
        "--dry-run, --plan-out and --gather exclude each other",
        ("x",),
    ),
    Case(
        "a reference without --dry-run",
        ("experiment", "fusion", "--out", "{tmp}/x", "--reference", "{tmp}/r.json"),
        2,
        "--reference belongs to --dry-run",
        ("x",),
    ),
    Case("a negative index", ("experiment", "run", "--plan", "{tmp}/p.json", "--index", "-1"), 2, "--index"),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_bad_usage_exits_2_with_one_line(case, tmp_path, capsys):
    check_case(case, tmp_path, capsys)


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, capsys):
    code = main(["experiment", "fusion", "--out", str(tmp_path / "x"), "--seeds", "1", "--dry-run"])
    out = capsys.readouterr().out
    assert code == 0 and "4 distinct runs (4 to train, 0 finished)" in out
    assert "prinet-k32-seed0-sequence-" in out and not (tmp_path / "x").exists()


def test_an_interruption_says_what_is_kept_and_how_to_continue(tmp_path):
    import argparse

    from prinet.commands.experiment import kept

    line = kept(argparse.Namespace(out=str(tmp_path / "exp")))
    assert str(tmp_path / "exp") in line and "the same command continues" in line
