"""`prinet simulate` given bad input: one line naming the option, key or file; nothing written."""

import pytest

from tests.fixtures.cli import SCENARIO, Case, check_case


def scenario_file(text: str | bytes):
    def prepare(tmp, ctx):
        path = tmp / "s.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())

    return prepare


def out_is_file(tmp, ctx):
    (tmp / "out").write_text("not a folder")
    (tmp / "s.yaml").write_text(SCENARIO)


def out_has_sequences(tmp, ctx):
    (tmp / "out" / "train" / "seq0001").mkdir(parents=True)
    (tmp / "s.yaml").write_text(SCENARIO)


ARGS = ("simulate", "--scenario", "{tmp}/s.yaml", "--out", "{tmp}/out", "--no-progress")
OK = scenario_file(SCENARIO)
CASES = [
    Case(
        "workers 0",
        (*ARGS, "--workers", "0"),
        2,
        "argument --workers: expected an integer >= 1",
        ("out",),
        OK,
    ),
    Case("workers -1", (*ARGS, "--workers", "-1"), 2, "argument --workers", ("out",), OK),
    Case("sequences 0", (*ARGS, "--sequences", "0"), 2, "argument --sequences", ("out",), OK),
    Case("seed -1", (*ARGS, "--seed", "-1"), 2, "argument --seed: expected an integer >= 0", ("out",), OK),
    Case(
        "lens_scale 0",
        ARGS,
        1,
        "s.yaml: rig: RigConfig.lens_scale: expected a number > 0",
        ("out",),
        scenario_file(SCENARIO.replace("lens_scale: 0.25", "lens_scale: 0")),
    ),
    Case(
        "lens_scale 40",
        ARGS,
        1,
        "rig.lens_scale 40 (51200 x 38400 px views, 2 process(es)) needs about",
        ("out",),
        scenario_file(SCENARIO.replace("lens_scale: 0.25", "lens_scale: 40")),
    ),
    Case(
        "malformed YAML",
        ARGS,
        1,
        "s.yaml: not valid YAML (expected ',' or ']', but got ':' at line 3, column 13)",
        ("out",),
        scenario_file("name: x\nrig: [1, 2\n  lens_scale: 0\n"),
    ),
    Case(
        "binary YAML",
        ARGS,
        1,
        "s.yaml: not a text (YAML) file",
        ("out",),
        scenario_file(b"\x89\xff\x00\x85" * 50),
    ),
    Case(
        "unknown key",
        ARGS,
        1,
        "s.yaml: rig: unknown key 'lens' for RigConfig",
        ("out",),
        scenario_file(SCENARIO.replace("lens_scale", "lens")),
    ),
    Case(
        "negative duration",
        ARGS,
        1,
        "s.yaml: top level: ScenarioConfig: need duration_s > 0",
        ("out",),
        scenario_file(SCENARIO.replace("duration_s:", "duration_s: -1  #")),
    ),
    Case(
        "unknown scenario",
        ("simulate", "--scenario", "nope", "--out", "{tmp}/out"),
        1,
        "unknown scenario",
        ("out",),
    ),
    Case("out is a file", ARGS, 1, "out: exists and is not a folder", (), out_is_file),
    Case(
        "sequences exist",
        ARGS,
        1,
        "train/seq0001 already exists (use --overwrite",
        ("out/calib.yaml",),
        out_has_sequences,
    ),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_simulate(case, tmp_path, capsys):
    check_case(case, tmp_path, capsys)
