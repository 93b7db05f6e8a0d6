"""The simulator's output: strict scenarios, clocks, exact read-back, reproducibility, boxes, the CLI."""

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest

from prinet import cli
from prinet.config import ConfigError
from prinet.data import files
from prinet.data.calib import read_calib
from prinet.data.mmaud import open_dataset
from prinet.data.sim.setup_cache import SetupCache
from prinet.data.sim.simulator import RigConfig, load_scenario, simulate, simulate_sequence, stream_times
from prinet.data.sim.trajectory import TrajectoryConfig


def tiny(**kw):
    cfg = load_scenario("quick")
    base = dict(
        duration_s=2.0, rig=RigConfig(lens_scale=0.125), trajectory=TrajectoryConfig(range_m=(5.0, 20.0))
    )
    return dataclasses.replace(cfg, **{**base, **kw})


def test_scenarios_load_strictly(tmp_path):
    quick, full = load_scenario("quick"), load_scenario("mmaud_like")
    assert quick.rig.lens_scale == 0.25 and full.rig.lens_scale == 1.0 and full.rig.baseline_m == 0.178
    assert [lc.name for lc in full.lidars] == ["livox_avia", "lidar_360"]
    assert full.drones == ("mavic3", "m30", "m300", "phantom4")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ntrajectory:\n  range_m: [5, 60]\n  speed: 3\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: trajectory: unknown key 'speed'"):
        load_scenario(bad)
    with pytest.raises(ValueError, match="unknown scenario.*available: .*mmaud_like.*quick"):
        load_scenario("nope")
    bad.write_text("drones: [mavic3, tello]\n")
    with pytest.raises(ValueError, match="unknown drone"):
        load_scenario(bad)


def test_stream_times_rate_jitter_and_drops():
    rng = np.random.default_rng(0)
    t_us, idx = stream_times(1706255000.0, 100.0, 30.0, 1.5, 0.02, rng)
    t = t_us / 1e6
    assert np.all(np.diff(t_us) > 0) and t.min() >= 1706255000.0 and t.max() < 1706255100.0
    assert 0.96 * 3000 < len(t) < 0.995 * 3000  # ~2% dropped
    resid = t - (t[0] - idx[0] / 30.0) - idx / 30.0  # deviation from the nominal grid
    assert np.std(resid) == pytest.approx(1.5e-3, rel=0.1)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """One tiny run, with every array the writer wrote recorded by path."""
    root = tmp_path_factory.mktemp("sim")
    written = {}
    real = files.write_npy

    def record(path, arr):  # sequences are written in .<name>.partial, renamed <name> when complete
        written[re.sub(r"/\.(seq\d+)\.partial/", r"/\1/", str(path))] = np.array(arr, copy=True)
        real(path, arr)

    mp = pytest.MonkeyPatch()
    mp.setattr(files, "write_npy", record)
    try:
        run = simulate(tiny(label_1x3_fraction=0.3, naming="seq1"), root, sequences=2, seed=3)
    finally:
        mp.undo()
    return root, run, written


def test_output_reads_back_exactly(sim_run):
    root, run, written = sim_run
    ds = open_dataset(root)
    assert [s.key for s in ds.sequences()] == ["train/seq1", "train/seq2"]
    calib = read_calib(root / "calib.yaml")
    assert calib.image_size == (120, 160) and calib.lidar_names == ("livox_avia", "lidar_360")
    n_1x3 = 0
    for seq, info in zip(ds.sequences(), run["sequences"]):
        for m in ("livox_avia", "lidar_360", "radar_enhance_pcl", "ground_truth", "class", "Image", "bbox"):
            assert len(seq.frames(m)) == info["frames"][m]
        for f in seq.frames("livox_avia") + seq.frames("lidar_360"):
            arr = written[str(f.path)]
            assert arr.shape == ((24000, 3) if f.modality == "livox_avia" else (20000, 3))
            np.testing.assert_array_equal(f.load(), arr[np.any(arr != 0, axis=1)])
            assert files.format_timestamp(round(f.t * 1e6)) == f.path.stem  # the name is the time
        for f in seq.frames("ground_truth"):
            arr = written[str(f.path)]
            n_1x3 += arr.shape == (1, 3)
            np.testing.assert_array_equal(f.load(), arr.reshape(3))
        for f in seq.frames("radar_enhance_pcl"):
            arr = written[str(f.path)]
            assert f.load().shape == ((0, 3) if arr.shape == (0,) else arr.shape)
        assert {f.load() for f in seq.frames("class")} == {info["class_id"]}
        samples = seq.samples()
        assert len(samples) >= 0.95 * info["frames"]["ground_truth"]
        left, right = samples[0].load_images()
        assert left.shape == right.shape == (120, 160, 3)
    assert n_1x3 > 0  # the (1, 3) quirk was exercised and read as (3,)
    assert (root / "simulation.yaml").is_file()


def test_boxes_agree_with_labels_and_calibration(sim_run):
    """The GT prism, projected through calib.yaml's rectified left camera, falls in the image's box."""
    root, _, _ = sim_run
    ds = open_dataset(root)
    calib = ds.calib
    inside = total = 0
    for seq in ds.sequences():
        for s in seq.samples():
            box = s.load_bbox()
            if box is None:
                continue
            assert box.shape == (2, 4) and np.all(box[:, 2:] > box[:, :2])
            p = calib.left.rect_from_lidar @ np.r_[s.load_label(), 1.0]
            uv, ok = calib.left.rectified.project(p[:3][None])
            dt = abs(s.timestamp("Image") - s.t)
            slack = (
                10.0 * dt * calib.left.rectified.fx / p[2] + 1.0
            )  # the drone moves <= 10 m/s between stamps
            total += 1
            inside += (
                ok[0]
                and box[0, 0] - slack <= uv[0, 0] <= box[0, 2] + slack
                and box[0, 1] - slack <= uv[0, 1] <= box[0, 3] + slack
            )
    assert total > 20 and inside == total


def test_avia_sees_the_drone_near_its_label(sim_run):
    root, _, _ = sim_run
    near = total = 0
    for seq in open_dataset(root).sequences():
        for s in seq.samples():
            pts, label = s.load_cloud("livox_avia"), s.load_label()
            zen = np.degrees(np.arccos(label[2] / np.linalg.norm(label)))
            if zen < 30:  # inside the Avia's field of view
                total += 1
                near += len(pts) > 0 and np.linalg.norm(pts - label, axis=1).min() < 2.0
    assert total > 20 and near / total > 0.8  # MMAUD: ~90% of frames have Avia points within 2 m


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "simulation.yaml":
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_seed_reproduces_bit_for_bit_whatever_the_workers(tmp_path):
    cfg = tiny(duration_s=1.0)
    simulate(cfg, tmp_path / "a", sequences=2, seed=7, workers=1)
    simulate(cfg, tmp_path / "b", sequences=2, seed=7, workers=2)
    simulate(cfg, tmp_path / "c", sequences=1, seed=8, workers=1)
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    a_seq1 = sorted(p.name for p in (tmp_path / "a/train/seq0001/Image").iterdir())
    assert a_seq1 != sorted(p.name for p in (tmp_path / "c/train/seq0001/Image").iterdir())
    assert not list(tmp_path.rglob(".*.tmp"))  # no temporaries left behind


def test_cached_setup_writes_the_same_files_as_a_fresh_one(tmp_path):
    """Sequence 2 simulated alone (its set-up built afresh) equals sequence 2 of a run whose SetupCache the
    sequences before it filled, and of a run whose beam budget holds only part of a flight's frames."""
    cfg = tiny(duration_s=1.0)
    simulate_sequence(cfg, 2, 5, tmp_path / "alone")
    simulate(cfg, tmp_path / "run", sequences=3, seed=5)  # one worker: one SetupCache for the three
    avia_frame = 24000 * 3 * 8  # bytes of one Avia frame's beams (float64)
    tight = SetupCache(beam_budget_bytes=12 * avia_frame)
    for i in range(3):
        simulate_sequence(cfg, i, 5, tmp_path / "tight", cache=tight)
    digests = {_digest(tmp_path / d / "train/seq0003") for d in ("alone", "run", "tight")}
    assert len(digests) == 1
    # the budget: the Avia's 10 frames of a 1 s flight, then 2 Mid-360 frames (20 000 beams), then no more
    assert tight.beam_bytes == 10 * avia_frame + 2 * 20000 * 3 * 8
    beams = tight.beams(cfg.lidars[0])
    assert beams(3) is beams(3) and not beams(3).flags.writeable  # shared between flights, so read-only
    assert beams(11) is not beams(11)  # past the budget: computed per call
    np.testing.assert_array_equal(beams(11), beams(11))
    rays = tight.pixel_rays(cfg.calib().left)
    assert rays is tight.pixel_rays(cfg.calib().left) and not rays.chunks[0][1].flags.writeable


def test_simulate_cli(tmp_path, capsys):
    scen = tmp_path / "s.yaml"
    scen.write_text(
        "name: t\nsequences: 1\nduration_s: 0.5\nrig:\n  lens_scale: 0.125\nradar:\n  enabled: false\n"
    )
    out = tmp_path / "out"
    assert cli.main(["simulate", "--scenario", str(scen), "--out", str(out), "--seed", "0"]) == 0
    assert "wrote 1 sequences" in capsys.readouterr().out
    assert (
        not (out / "train/seq0001/radar_enhance_pcl").exists()
        and read_calib(out / "calib.yaml").radar is None
    )
    assert cli.main(["simulate", "--scenario", str(scen), "--out", str(out)]) == 1
    assert "train/seq0001 already exists" in capsys.readouterr().err
    assert cli.main(["inspect", "--data", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert (
        rep["expected_modalities"] == ["Image", "livox_avia", "lidar_360"] and rep["totals"]["bad_files"] == 0
    )
    assert cli.main(["simulate", "--scenario", "nope", "--out", str(out)]) == 1
    assert capsys.readouterr().err.count("\n") == 1


PEAKS = """
import sys, tracemalloc
from pathlib import Path
from tests.data.test_simulator import tiny
from prinet.data.sim.simulator import simulate_sequence
out = Path(sys.argv[1])
for k, duration in enumerate((0.5, 2.0)):
    tracemalloc.start()
    simulate_sequence(tiny(duration_s=duration), 0, 0, out / str(k))
    print(tracemalloc.get_traced_memory()[1])
    tracemalloc.stop()
"""


def test_memory_does_not_grow_with_sequence_length(tmp_path):
    # In a fresh interpreter: in the full suite the longer flight's peak grew with what earlier tests left in
    # the process (11.5-17.5 MB against 9.7 MB), while the simulator alone streams.
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [sys.executable, "-c", PEAKS, str(tmp_path)], cwd=root, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    peaks = [int(line) for line in done.stdout.split()]
    assert peaks[1] < 1.15 * peaks[0]  # 4x the frames, the same peak: frames stream to disk


def test_withheld_labels_go_to_the_official_csv(tmp_path):
    from prinet.data.results import read_results_csv

    run = simulate(
        tiny(duration_s=1.0, split="val", withhold_labels=True, naming="seq1"), tmp_path, sequences=1
    )
    seq = open_dataset(tmp_path).sequence("val/seq1")
    assert not seq.has_labels and "ground_truth" not in seq.modalities
    rows = read_results_csv(tmp_path / "val_labels.csv")
    assert len(rows) > 15 and {r.sequence for r in rows} == {"seq1"}
    assert {r.classification for r in rows} == {run["sequences"][0]["class_id"]}
    samples = seq.samples(ref_t=np.array([r.timestamp for r in rows]))  # pair at the answer key's times
    assert len(samples) >= 0.9 * len(rows) and all(s.load_label() is None for s in samples)


def test_rerun_replaces_a_sequence_without_mixing(tmp_path):
    cfg = tiny(duration_s=0.5)
    simulate(cfg, tmp_path, sequences=1, seed=1)
    simulate(cfg, tmp_path, sequences=1, seed=2)
    fresh = tmp_path / "fresh"
    simulate(cfg, fresh, sequences=1, seed=2)
    names = sorted(p.name for p in (tmp_path / "train/seq0001/Image").iterdir())
    assert names == sorted(p.name for p in (fresh / "train/seq0001/Image").iterdir())
    assert not list((tmp_path / "train").glob(".*"))  # no partial folder left


def test_the_held_out_scenario_differs_from_quick_in_drones_and_trees_only_where_stated():
    from prinet.data.sim.simulator import load_scenario

    held, quick = load_scenario("heldout"), load_scenario("quick")
    assert held.drones == ("mavic2", "avata", "phantom4", "m300") and held.scene.n_trees == (6, 14)
    assert (held.clocks.camera_hz, held.clocks.label_hz, held.rig) == (10.0, 5.0, quick.rig)


def test_the_full_resolution_classes_scenario_is_heldout_classes_at_mmaud_s_resolution():
    import dataclasses

    from prinet.data.sim.simulator import load_scenario

    full, quarter = load_scenario("heldout_classes_full"), load_scenario("heldout_classes")
    assert (full.rig.lens_scale, quarter.rig.lens_scale) == (1.0, 0.25)
    same = dataclasses.replace(
        full,
        name=quarter.name,
        description=quarter.description,
        rig=quarter.rig,
        image=dataclasses.replace(full.image, noise_bank_frames=quarter.image.noise_bank_frames),
    )
    assert same == quarter
