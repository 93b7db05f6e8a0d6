"""`prinet demo` given bad options: refused before it simulates or preprocesses anything."""

import pytest
import yaml

from tests.fixtures.cli import Case, check_case


def out_is_file(tmp, ctx):
    (tmp / "demo").write_text("x")


def other_simulation(tmp, ctx):
    (tmp / "demo" / "data").mkdir(parents=True)
    (tmp / "demo" / "data" / "simulation.yaml").write_text(
        yaml.safe_dump({"scenario": {"name": "other"}, "seed": 3})
    )


ARGS = ("demo", "--out", "{tmp}/demo", "--no-progress", "--sequences", "7", "--duration", "1")
CASES = [
    Case(
        "max-steps 0",
        (*ARGS, "--max-steps", "0"),
        2,
        "argument --max-steps: expected an integer >= 1",
        ("demo",),
    ),
    Case(
        "max-epochs 0", (*ARGS, "--max-epochs", "0"), 2, "unrecognized arguments: --max-epochs 0", ("demo",)
    ),
    Case(
        "duration 0",
        ("demo", "--out", "{tmp}/demo", "--duration", "0"),
        2,
        "argument --duration: expected a number > 0",
        ("demo",),
    ),
    Case(
        "workers 0", (*ARGS, "--workers", "0"), 2, "argument --workers: expected an integer >= 1", ("demo",)
    ),
    Case("seed -1", (*ARGS, "--seed", "-1"), 2, "argument --seed", ("demo",)),
    Case(
        "too few flights",
        ("demo", "--out", "{tmp}/demo", "--sequences", "3"),
        1,
        "--sequences 3: too few flights for the demo's split (kfold: 5 folds need at least 5 sequences",
        ("demo",),
    ),
    Case("out is a file", ARGS, 1, "demo: exists and is not a folder", (), out_is_file),
    Case(
        "another simulation in out",
        ARGS,
        1,
        "holds another simulation (scenario or seed differ); use another --out",
        ("demo/cache", "demo/runs"),
        other_simulation,
    ),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_demo(case, tmp_path, capsys):
    check_case(case, tmp_path, capsys)
