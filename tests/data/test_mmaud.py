import numpy as np
import pytest

from prinet.data import files
from prinet.data.files import DataFileError
from prinet.data.mmaud import open_dataset
from prinet.data.pairing import PairingConfig
from prinet.data.results import ResultRow, read_results_csv, write_results_csv
from tests.data.conftest import write_sequence


def test_lists_splits_and_both_sequence_namings(tiny_root):
    ds = open_dataset(tiny_root)
    assert ds.splits == ("train", "val")
    assert [s.key for s in ds.sequences()] == ["train/seq0001", "train/seq2", "val/seq1"]
    assert [s.number for s in ds.sequences("train")] == [1, 2]
    assert ds.sequence("val/seq1").has_labels is False
    assert ds.calib is None
    with pytest.raises(ValueError, match="no split 'test'"):
        ds.sequences("test")
    # a split folder and a sequence folder open too
    assert [s.key for s in open_dataset(tiny_root / "train").sequences()] == ["train/seq0001", "train/seq2"]
    assert [s.key for s in open_dataset(tiny_root / "val" / "seq1").sequences()] == ["val/seq1"]
    with pytest.raises(ValueError, match="no sequences found"):
        open_dataset(tiny_root / "train" / "seq0001" / "Image")


def test_timestamps_are_floats_parsed_from_names(tiny_root):
    seq = open_dataset(tiny_root).sequence("train/seq0001")
    names = sorted((tiny_root / "train/seq0001/Image").iterdir())
    assert any(
        not p.stem.endswith("0") and len(p.stem.split(".")[1]) < 6 for p in names
    )  # trailing zeros dropped
    np.testing.assert_array_equal(seq.timestamps("Image"), np.sort([float(p.stem) for p in names]))


def test_samples_pair_nearest_within_gate_and_load_exactly(tmp_path):
    base = 1706255621.0
    img = [f"{base + 0.033 * k:.6f}" for k in range(30)]
    avia = [f"{base + 0.1 * k + 0.004:.6f}" for k in range(10)]
    gt = [f"{base + 0.05 * k + 0.01:.6f}" for k in range(20)]
    written = write_sequence(tmp_path / "train" / "seq7", img, avia, avia, avia[::3], gt, label_1x3=True)
    seq = open_dataset(tmp_path).sequence("seq7")
    samples = seq.samples(gate_ms=50)
    t_img, t_avia = np.array(img, float), np.array(avia, float)
    expect = [
        t for t in np.array(gt, float) if np.abs(t_avia - t).min() <= 0.05 and np.abs(t_img - t).min() <= 0.05
    ]
    assert [s.t for s in samples] == expect
    for s in samples:
        assert s.reference == "ground_truth"
        assert s.timestamp("Image") == t_img[np.argmin(np.abs(t_img - s.t))]
        left, right = s.load_images()
        np.testing.assert_array_equal(left, written["Image"][s.timestamp("Image")][0])
        np.testing.assert_array_equal(right, written["Image"][s.timestamp("Image")][1])
        np.testing.assert_array_equal(
            s.load_cloud("livox_avia"), written["livox_avia"][s.timestamp("livox_avia")]
        )
        np.testing.assert_array_equal(
            s.load_label(), written["ground_truth"][s.t]
        )  # (1, 3) files read as (3,)
        assert s.load_label().shape == (3,) and isinstance(s.load_class(), int)
        if s.has("radar_enhance_pcl"):
            assert s.load_cloud("radar_enhance_pcl").shape == (0, 3)  # empty radar accepted
        assert s.load_bbox() is None
    assert any(not s.has("radar_enhance_pcl") for s in samples)  # optional modality: only when near
    p = seq.pair(PairingConfig(gate_ms=50))
    assert p.n_paired == len(samples) and p.n_reference == 20


def test_unlabelled_sequence_pairs_on_lidar_frames(tiny_root):
    seq = open_dataset(tiny_root).sequence("val/seq1")
    samples = seq.samples()
    assert [s.t for s in samples] == list(seq.timestamps("livox_avia"))
    assert all(
        s.reference == "livox_avia" and s.load_label() is None and s.load_class() is None for s in samples
    )
    template_t = seq.timestamps("Image")[::4]
    # times of a submission template (here every 4th image: 0, 132, 264 ms) are all within 50 ms of a frame
    assert [s.t for s in seq.samples(ref_t=template_t)] == list(template_t)


def test_missing_modality_folder_names_it(tiny_root):
    import shutil

    shutil.rmtree(tiny_root / "train" / "seq2" / "livox_avia")
    seq = open_dataset(tiny_root).sequence("train/seq2")
    with pytest.raises(DataFileError, match="missing modality folder 'livox_avia'") as info:
        seq.samples()
    assert str(tiny_root / "train" / "seq2" / "livox_avia") in str(info.value)


def test_bad_names_raise_or_are_skipped(tiny_root):
    folder = tiny_root / "train" / "seq0001" / "livox_avia"
    (folder / "oops.npy").write_bytes(b"")
    (folder / ".hidden.tmp").write_bytes(b"")  # hidden files (our temporaries) are ignored
    first = sorted(folder.glob("*.npy"))[0]
    files.write_npy(folder / (first.stem + "00.npy"), np.zeros((1, 3)))  # the same time written differently
    with pytest.raises(
        DataFileError, match=r"00400.npy: duplicate timestamp \(same time as 1706255621.004.npy\)"
    ):
        open_dataset(tiny_root).sequence("train/seq0001").frames("livox_avia")
    seq = open_dataset(tiny_root, skip_bad=True).sequence("train/seq0001")
    assert len(seq.frames("livox_avia")) == 4
    reasons = sorted(b.reason.split(" ")[0] for b in seq.bad_files)
    assert len(seq.bad_files) == 2 and reasons == ["duplicate", "file"]


def test_results_csv_round_trip_and_template(tmp_path):
    rows = [
        ResultRow("seq0001", 1706255054.386069, (1.5, -2.25, 30.125), 2),
        ResultRow("seq2", 1706255085.3, (0.1, 0.2, 0.3), 0),
    ]
    path = tmp_path / "mmaud_results.csv"
    write_results_csv(path, rows)
    text = path.read_text().splitlines()
    assert text[0] == "Sequence,Timestamp,Position,Classification"
    assert text[1] == 'seq0001,1706255054.386069,"[1.5, -2.25, 30.125]",2'
    assert read_results_csv(path) == rows
    template = tmp_path / "val.csv"
    template.write_text(
        ' Sequence , Timestamp , Position , Classification \nseq1,1706255054.386069,"(x,y,z)",\n'
    )
    (row,) = read_results_csv(template)
    assert row == ResultRow("seq1", 1706255054.386069, None, None)
    template.write_text("Sequence,Timestamp,Position\nseq1,abc,\n")
    with pytest.raises(ValueError, match=r"val.csv:2: Timestamp 'abc'"):
        read_results_csv(template)
