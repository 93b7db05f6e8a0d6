import json

import numpy as np

from prinet import cli
from prinet.data import files


def _run(capsys, *argv):
    rc = cli.main(["inspect", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_inspect_json_figures(tiny_root, capsys):
    rc, out, _ = _run(capsys, "--data", str(tiny_root), "--json")
    assert rc == 0
    rep = json.loads(out)
    assert rep["splits"] == ["train", "val"] and rep["calib"] is None
    t = rep["totals"]
    assert t["sequences"] == 3 and t["sequences_with_labels"] == 2
    assert t["frames"]["Image"] == 12 + 6 + 12 and t["frames"]["ground_truth"] == 8 + 4
    s1 = rep["sequences"][0]
    assert s1["key"] == "train/seq0001" and s1["frames"]["livox_avia"] == 4
    assert abs(s1["rates"]["livox_avia"]["rate_hz"] - 10.0) < 1e-4
    assert abs(s1["rates"]["Image"]["median_gap_ms"] - 33.0) < 1e-3
    # GT at base+0.01+0.05k, k<8; avia at base+0.004+0.1k, k<4: the last GT time is 56 ms from any frame
    assert s1["pairing"]["n_reference"] == 8 and s1["pairing"]["n_paired"] == 7
    assert s1["pairing"]["dropped"] == {"Image": 0, "livox_avia": 1}
    assert s1["empty_clouds"] == {"livox_avia": 0, "lidar_360": 0, "radar_enhance_pcl": 2}
    assert s1["mean_points"]["livox_avia"] == 12
    val = rep["sequences"][2]
    assert val["pairing"]["reference"] == "livox_avia" and val["pairing"]["n_paired"] == 4
    assert t["bad_files"] == 0 and rep["bad_files"] == []


def test_corrupt_file_is_one_line_error_or_skipped(tiny_root, capsys):
    bad = sorted((tiny_root / "train" / "seq0001" / "livox_avia").glob("*.npy"))[1]
    bad.write_bytes(b"garbage")
    rc, out, err = _run(capsys, "--data", str(tiny_root))
    assert rc == 1 and out == ""
    assert err.strip().count("\n") == 0 and str(bad) in err and "Traceback" not in err
    rc, out, err = _run(capsys, "--data", str(tiny_root), "--json", "--skip-bad")
    rep = json.loads(out)
    assert rc == 0 and rep["totals"]["bad_files"] == 1 and rep["bad_files"][0]["path"] == str(bad)
    s1 = rep["sequences"][0]
    # the broken avia frame (t = .104) served the GT times .06 and .11: those samples are not usable
    assert s1["pairing"]["n_paired"] == 7 and s1["pairing"]["n_usable"] == 5


def test_missing_folder_and_truncated_png(tiny_root, capsys):
    import shutil

    shutil.rmtree(tiny_root / "val" / "seq1" / "lidar_360")
    png = sorted((tiny_root / "train" / "seq2" / "Image").glob("*.png"))[0]
    png.write_bytes(png.read_bytes()[:40])
    rc, _, err = _run(capsys, "--data", str(tiny_root))
    assert rc == 1 and str(png) in err and "truncated PNG" in err
    rc, out, _ = _run(capsys, "--data", str(tiny_root), "--skip-bad")
    assert rc == 0 and "totals: 3 sequences" in out
    assert "missing: val/seq1: lidar_360 (not needed to preprocess)" in out and str(png) in out
    assert "missing modality folder" not in out  # an absent optional sensor is not a bad file


def test_no_content_mode_reads_names_only(tiny_root, capsys):
    files.write_npy(tiny_root / "train" / "seq2" / "livox_avia" / "1706255621.5.npy", np.zeros((2, 2)))
    rc, out, _ = _run(capsys, "--data", str(tiny_root), "--json", "--no-content")
    assert rc == 0 and json.loads(out)["totals"]["frames"]["livox_avia"] == 4 + 3 + 4
