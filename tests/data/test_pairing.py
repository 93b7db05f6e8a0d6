import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from prinet.data.pairing import nearest_within, pair_timestamps


def _nearest_loop(ref_t, t, gate_s):
    """Obviously correct: scan every candidate; ties go to the earlier time."""
    out = []
    for r in ref_t:
        best, best_d = -1, np.inf
        for j in sorted(range(len(t)), key=lambda j: t[j]):
            d = abs(t[j] - r)
            if d < best_d:
                best, best_d = j, d
        out.append(best if best_d <= gate_s else -1)
    return np.array(out, np.int64)


times = st.lists(
    st.integers(0, 400).map(lambda k: 1706255621.0 + k * 0.0075), min_size=0, max_size=30, unique=True
)


@given(
    ref=times, t=times, gate_ms=st.sampled_from([5.0, 20.0, 50.0]), shuffle=st.randoms(use_true_random=False)
)
def test_nearest_within_matches_loop(ref, t, gate_ms, shuffle):
    shuffle.shuffle(t)  # unsorted input must work
    ref_t, t_arr = np.array(ref, float), np.array(t, float)
    idx, dt = nearest_within(ref_t, t_arr, gate_ms * 1e-3)
    np.testing.assert_array_equal(idx, _nearest_loop(ref_t, t_arr, gate_ms * 1e-3))
    ok = idx >= 0
    np.testing.assert_allclose(dt[ok], t_arr[idx[ok]] - ref_t[ok])
    assert np.all(np.isnan(dt[~ok]))


def test_ties_go_to_the_earlier_frame_and_gate_is_inclusive():
    idx, _ = nearest_within(np.array([1.0]), np.array([1.25, 0.75]), 0.25)
    assert idx.tolist() == [1]
    idx, _ = nearest_within(np.array([1.0, 2.0]), np.array([1.05]), 0.05 + 1e-12)
    assert idx.tolist() == [0, -1]


def test_pairing_counts_drops_by_modality():
    gt = np.array([0.00, 0.05, 0.10, 0.15, 0.20, 0.40])
    image = np.array([0.01, 0.06, 0.11, 0.16, 0.21])  # none near 0.40
    avia = np.array([0.00, 0.10, 0.20])  # 0.05, 0.15 (50 ms away) and 0.40 lie outside a 49 ms gate
    radar = np.array([0.39])
    p = pair_timestamps(
        {"ground_truth": gt, "Image": image, "livox_avia": avia, "radar": radar},
        "ground_truth",
        ("Image", "livox_avia"),
        gate_ms=49.0,
    )
    assert p.keep.tolist() == [True, False, True, False, True, False]
    assert p.dropped == {"Image": 1, "livox_avia": 3}
    assert (p.n_reference, p.n_paired, p.n_dropped) == (6, 3, 3)
    assert p.matched["radar"] == 1 and p.index["radar"].tolist() == [-1, -1, -1, -1, -1, 0]
    s = p.summary()
    assert s["yield"] == 0.5 and s["median_abs_dt_ms"]["ground_truth"] == 0.0
    np.testing.assert_allclose(s["median_abs_dt_ms"]["Image"], 10.0)
