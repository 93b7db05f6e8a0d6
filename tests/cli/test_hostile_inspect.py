"""`prinet inspect` given bad data: one line naming the file; an absent sensor folder that preprocessing does not
need is reported, not refused."""

import shutil

import cv2
import numpy as np
import pytest

from prinet.cli import main
from tests.fixtures.cli import Case, check_case


def damaged(folder: str, change):
    """Copy the session's dataset to ``{tmp}/data`` and apply ``change(path)`` to the 4th file of ``folder``."""

    def prepare(tmp, ctx):
        shutil.copytree(ctx["sim_data"], tmp / "data")
        if folder == "calib.yaml":
            change(tmp / "data" / "calib.yaml")
        else:
            change(sorted((tmp / "data" / "train" / "seq0001" / folder).iterdir())[3])

    return prepare


def remove(path):
    shutil.rmtree(path.parent)


ARGS = ("inspect", "--data", "{tmp}/data")
CASES = [
    Case(
        "gate 0",
        ("inspect", "--data", "{sim_data}", "--gate-ms", "0"),
        2,
        "argument --gate-ms: expected a number > 0",
    ),
    Case(
        "gate nan",
        ("inspect", "--data", "{sim_data}", "--gate-ms", "nan"),
        2,
        "argument --gate-ms: expected a finite",
    ),
    Case(
        "binary calib.yaml",
        ARGS,
        1,
        "calib.yaml: not a text (YAML) file",
        (),
        damaged("calib.yaml", lambda p: p.write_bytes(bytes(range(256)) * 4)),
    ),
    Case(
        "malformed calib.yaml",
        ARGS,
        1,
        "calib.yaml: not valid YAML (",
        (),
        damaged("calib.yaml", lambda p: p.write_text("cameras: {left: [\n")),
    ),
    Case(
        "no livox_avia folder",
        ARGS,
        1,
        "missing modality folder 'livox_avia'",
        (),
        damaged("livox_avia", remove),
    ),
    Case(
        "complex cloud",
        ARGS,
        1,
        "expected a point cloud of shape (N, 3), found complex64",
        (),
        damaged("livox_avia", lambda p: np.save(p, np.load(p).astype(np.complex64))),
    ),
    Case(
        "label 1e9 m",
        ARGS,
        1,
        "lies beyond 10000 m of the LiDAR",
        (),
        damaged("ground_truth", lambda p: np.save(p, np.array([0.0, 1e9, 0.0]))),
    ),
    Case(
        "wrong-size PNG",
        ARGS,
        1,
        "png: view size 30x50 differs from calib.yaml's 320x240",
        (),
        damaged("Image", lambda p: cv2.imwrite(str(p), np.zeros((50, 60, 3), np.uint8))),
    ),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_inspect(case, sim_data, tmp_path, capsys):
    check_case(case, tmp_path, capsys, sim_data=sim_data)


def test_absent_optional_sensor_folders_are_reported_not_refused(sim_data, tmp_path, capsys):
    shutil.copytree(sim_data, tmp_path / "data")
    for name in ("lidar_360", "radar_enhance_pcl"):
        shutil.rmtree(tmp_path / "data" / "train" / "seq0002" / name)
    assert main(["inspect", "--data", str(tmp_path / "data")]) == 0
    out = capsys.readouterr().out
    assert "missing: train/seq0002: lidar_360, radar_enhance_pcl (not needed to preprocess)" in out
    assert "0 bad files" in out and "missing: train/seq0001" not in out
