import numpy as np
import pytest

from prinet.data import files
from prinet.data.files import DataFileError


def test_timestamp_text_round_trips_exactly_and_drops_trailing_zeros():
    rng = np.random.default_rng(0)
    for t_us in rng.integers(1_600_000_000_000_000, 1_800_000_000_000_000, size=2000):
        text = files.format_timestamp(int(t_us))
        assert files.parse_timestamp(text) == int(t_us) / 1e6
        assert not text.endswith("0") or text.endswith(".0")
    assert files.format_timestamp(1706255621_714190) == "1706255621.71419"
    assert files.format_timestamp(1706255621_000000) == "1706255621.0"
    assert files.parse_timestamp("1706255621.71419") == 1706255621.71419
    assert files.parse_timestamp("1706255621") == 1706255621.0


@pytest.mark.parametrize("bad", ["abc", "1e9", "nan", "inf", "-1.5", "1.2.3", ""])
def test_parse_timestamp_rejects_non_decimal_names(bad):
    with pytest.raises(ValueError, match="not a timestamp"):
        files.parse_timestamp(bad)


def test_read_cloud_drops_zero_rows_and_accepts_empty_and_extra_columns(tmp_path):
    pts = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [0.0, 0.0, 4.0], [0.0, 0.0, 0.0]])
    files.write_npy(tmp_path / "a.npy", pts)
    np.testing.assert_array_equal(files.read_cloud(tmp_path / "a.npy"), pts[[0, 2]])
    files.write_npy(tmp_path / "e.npy", np.zeros((0,)))
    assert files.read_cloud(tmp_path / "e.npy").shape == (0, 3)
    files.write_npy(tmp_path / "z.npy", np.zeros((24000, 3)))
    assert files.read_cloud(tmp_path / "z.npy").shape == (0, 3)
    files.write_npy(tmp_path / "i.npy", np.array([[1.0, 2.0, 3.0, 0.5]], np.float32))
    out = files.read_cloud(tmp_path / "i.npy")
    assert out.dtype == np.float64 and out.tolist() == [[1.0, 2.0, 3.0]]


@pytest.mark.parametrize(
    "arr, match",
    [
        (np.zeros((5, 2)), r"shape \(N, 3\)"),
        (np.zeros((2, 3, 3)), r"shape \(N, 3\)"),
    ],
)
def test_read_cloud_errors_name_the_file(tmp_path, arr, match):  # (NaN rows are not an error: see below)
    path = tmp_path / "bad.npy"
    files.write_npy(path, arr)
    with pytest.raises(DataFileError, match=match) as info:
        files.read_cloud(path)
    assert str(path) in str(info.value) and info.value.path == path


def test_corrupt_npy_is_one_clear_error(tmp_path):
    path = tmp_path / "1.5.npy"
    path.write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(DataFileError, match="not a readable .npy") as info:
        files.read_label(path)
    assert str(path) in str(info.value)


def test_labels_classes_boxes(tmp_path):
    files.write_npy(tmp_path / "l3.npy", np.array([1.0, 2.0, 3.0]))
    files.write_npy(tmp_path / "l13.npy", np.array([[1.0, 2.0, 3.0]]))
    files.write_npy(tmp_path / "l23.npy", np.zeros((2, 3)))
    assert files.read_label(tmp_path / "l3.npy").tolist() == [1.0, 2.0, 3.0]
    assert files.read_label(tmp_path / "l13.npy").shape == (3,)
    with pytest.raises(DataFileError, match=r"\(3,\) or \(1, 3\), found float64 \(2, 3\)"):
        files.read_label(tmp_path / "l23.npy")
    files.write_npy(tmp_path / "c.npy", np.array([3]))
    files.write_npy(tmp_path / "cf.npy", np.array([2.0]))
    files.write_npy(tmp_path / "cbad.npy", np.array([2.5]))
    assert files.read_class(tmp_path / "c.npy") == 3
    assert files.read_class(tmp_path / "cf.npy") == 2
    with pytest.raises(DataFileError, match="integer class id"):
        files.read_class(tmp_path / "cbad.npy")
    files.write_npy(tmp_path / "b.npy", np.array([[1.0, 2.0, 5.0, 6.0], [0.5, 2.0, 4.5, 6.0]]))
    assert files.read_bbox(tmp_path / "b.npy").shape == (2, 4)
    files.write_npy(tmp_path / "bbad.npy", np.array([[5.0, 2.0, 1.0, 6.0], [0.5, 2.0, 4.5, 6.0]]))
    with pytest.raises(DataFileError, match="u0 <= u1"):
        files.read_bbox(tmp_path / "bbad.npy")


def test_image_pair_round_trip_and_truncation(tmp_path):
    rng = np.random.default_rng(1)
    left = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    right = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    path = tmp_path / "1.0.png"
    files.write_image_pair(path, left, right)
    l2, r2 = files.read_image_pair(path)
    np.testing.assert_array_equal(l2, left)
    np.testing.assert_array_equal(r2, right)
    assert files.check_png(path) == (5, 14)
    data = path.read_bytes()
    cut = tmp_path / "2.0.png"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataFileError, match="truncated PNG"):
        files.check_png(cut)
    junk = tmp_path / "3.png"
    junk.write_bytes(b"not a png")
    with pytest.raises(DataFileError, match="not a decodable PNG") as info:
        files.read_image_pair(junk)
    assert str(junk) in str(info.value)


def test_atomic_write_leaves_no_half_file(tmp_path, monkeypatch):
    path = tmp_path / "1.0.npy"
    files.write_npy(path, np.ones(3))

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        files.write_npy(path, np.zeros(5))
    monkeypatch.undo()
    assert np.load(path).tolist() == [1.0, 1.0, 1.0]  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["1.0.npy"]  # no temporary left behind


def test_read_cloud_keeps_non_finite_rows_for_the_consumer_to_count(tmp_path):
    path = tmp_path / "nan.npy"
    files.write_npy(path, np.array([[np.nan, 1.0, 2.0], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]))
    out = files.read_cloud(path)
    assert out.shape == (2, 3) and np.isnan(out[0, 0]) and out[1].tolist() == [1.0, 2.0, 3.0]
