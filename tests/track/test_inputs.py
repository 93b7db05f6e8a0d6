"""Boundary checks: a one-line ValueError naming the function, the argument, expected and found."""

from __future__ import annotations

import numpy as np
import pytest

from prinet.track import TrackConfig, filter_forward, smooth

T = np.array([0.0, 0.1, 0.2])
POS = np.array([[0.0, 0.0, 10.0], [0.1, 0.0, 10.0], [0.2, 0.0, 10.0]])
SIG = np.full((3, 3), 0.1)
Q = np.array([0.05, 0.15])


def _with(**kw):
    args = {"t": T, "pos": POS, "sigma": SIG, "query_t": Q}
    args.update(kw)
    return args


def _nan_at(a, idx):
    a = a.copy()
    a[idx] = np.nan
    return a


BAD = {
    "pos_shape": (_with(pos=POS[:, :2]), r"pos: expected shape \(3, 3\) \(M = len\(t\)\), found \(3, 2\)"),
    "pos_rows": (_with(pos=POS[:2]), r"pos: expected shape \(3, 3\) \(M = len\(t\)\), found \(2, 3\)"),
    "sigma_rank": (_with(sigma=SIG[:, 0]), r"sigma: expected shape \(3, 3\) \(M = len\(t\)\), found \(3,\)"),
    "t_rank": (_with(t=T[:, None]), r"t: expected shape \(N,\), found \(3, 1\)"),
    "t_inf": (_with(t=np.array([0.0, np.inf, 0.2])), r"t: expected finite times, found inf at index \(1,\)"),
    "pos_nan": (_with(pos=_nan_at(POS, (2, 1))), r"pos: expected finite values, found nan at index \(2, 1\)"),
    "sigma_zero": (
        _with(sigma=np.where(np.eye(3, dtype=bool), 0.0, SIG)),
        r"sigma: expected > 0, found \[0.0, 0.1, 0.1\] at row 0",
    ),
    "sigma_negative": (_with(sigma=-SIG), r"sigma: expected > 0, found \[-0.1, -0.1, -0.1\] at row 0"),
    "query_nan": (
        _with(query_t=np.array([0.1, np.nan])),
        r"query_t: expected finite times, found nan at index \(1,\)",
    ),
    "query_rank": (_with(query_t=np.zeros((2, 2))), r"query_t: expected shape \(N,\), found \(2, 2\)"),
}


@pytest.mark.parametrize("fn", [smooth, filter_forward], ids=["smooth", "filter_forward"])
@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_inputs_raise_one_line_errors(fn, case):
    args, pattern = BAD[case]
    with pytest.raises(ValueError, match=rf"^{fn.__name__}: {pattern}$") as info:
        fn(**args)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("motion", "cj", r"TrackConfig.motion: expected one of \('cv', 'ca'\), found 'cj'"),
        ("accel_sigma", 0.0, r"TrackConfig.accel_sigma: expected None or > 0, found 0.0"),
        ("gate_chi2", -1.0, r"TrackConfig.gate_chi2: expected a positive finite number, found -1.0"),
        ("max_gap_s", float("nan"), r"TrackConfig.max_gap_s: expected a positive finite number, found nan"),
        ("max_extrapolation_s", -0.5, r"TrackConfig.max_extrapolation_s: expected >= 0, found -0.5"),
        ("reinit_after", 0, r"TrackConfig.reinit_after: expected an int >= 1, found 0"),
    ],
)
def test_bad_config_raises(field, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        TrackConfig(**{field: value})


def test_defaults_resolve_per_motion():
    assert TrackConfig().noise_density == pytest.approx(1.0**2)
    assert TrackConfig(motion="ca").noise_density == pytest.approx(0.5**2)
    assert TrackConfig(motion="ca", accel_sigma=2.0).noise_density == pytest.approx(4.0)
    assert (TrackConfig().state_dim, TrackConfig(motion="ca").state_dim) == (2, 3)


def test_lists_are_accepted_and_inputs_left_alone():
    pos = POS.copy()
    ans = smooth(T.tolist(), pos.tolist(), SIG.tolist(), Q.tolist())
    assert ans.position.shape == (2, 3) and ans.source.tolist() == ["track", "track"]
    ans.position[:] = 0.0
    np.testing.assert_array_equal(pos, POS)
