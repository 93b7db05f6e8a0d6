"""prinet.score: every label counted, unanswered ones filled with the nearest answer, the parts beside it."""

import numpy as np
import pytest

from prinet.data.results import ResultRow
from prinet.deploy.instants import Answers
from prinet.score import Labels, labels_of_rows, score_results


def _labels():
    t = 100.0 + np.arange(6) * 0.2
    pos = np.stack([np.arange(6.0), np.zeros(6), np.full(6, 10.0)], axis=1)
    return {"seq1": Labels(t, pos), "seq2": Labels(np.array([5.0, 5.2]), np.ones((2, 3)))}


def test_every_label_counts_and_unanswered_ones_take_the_nearest_answer():
    labels = _labels()
    t = labels["seq1"].t
    # answers at labels 0, 1 and 4 (label 1 off by 0.5 m in x), none for seq2
    rows = [
        ResultRow("seq1", float(t[i]), (float(x), 0.0, 10.0), None) for i, x in ((0, 0.0), (1, 1.5), (4, 4.0))
    ]
    rows.append(ResultRow("seq7", 1.0, (0.0, 0.0, 0.0), None))  # a sequence without labels: counted, ignored
    s = score_results(rows, labels)
    assert (s["labels"], s["answered"], s["uncovered_labels"], s["rows_without_labels"]) == (8, 3, 2, 1)
    assert s["coverage"] == pytest.approx(3 / 8)
    # filled: label 2 <- answer at 1 (x 1.5 vs 2), label 3 <- answer at 4 (x 4 vs 3), label 5 <- 4 (4 vs 5)
    x_err = np.array([0.0, 0.5, 0.5, 1.0, 0.0, 1.0])
    assert s["all_labels"]["rmse_m"]["x"] == pytest.approx(np.sqrt(np.mean(x_err**2)), abs=1e-12)
    assert s["all_labels"]["count"] == 6 and s["answered_labels"]["count"] == 3
    assert s["answered_labels"]["rmse_m"]["x"] == pytest.approx(np.sqrt(0.25 / 3), abs=1e-12)
    assert s["per_sequence"]["seq2"] == {"labels": 2, "answered": 0}
    assert s["per_sequence"]["seq1"]["answered"] == 3 and len(s["per_sequence"]["seq1"]["error_m"]) == 6


def test_the_side_file_gives_the_frame_part_and_the_gap_bins():
    labels = {"seq1": _labels()["seq1"]}
    t = labels["seq1"].t
    rows = [ResultRow("seq1", float(x), (float(i), 0.0, 10.0), None) for i, x in enumerate(t)]
    n = len(t)
    nan3 = np.full((n, 3), np.nan)
    src = np.array(["frame", "track", "track", "frame", "extrapolated", "extrapolated"], object)
    gap = np.array([0.0, 0.2, 0.6, 0.0, 1.5, 4.0])
    detail = Answers(["seq1"] * n, t, np.zeros((n, 3)), np.ones((n, 3)), src, np.zeros(n, np.int64), gap, nan3,
                     nan3, np.zeros(n, bool), np.zeros(n, bool))  # fmt: skip
    s = score_results(rows, labels, detail)
    assert s["frame_answered_labels"]["count"] == 2
    assert [b["count"] for b in s["by_gap_s"]] == [3, 1, 1, 1]


def test_bad_results_are_refused_with_the_row():
    labels = _labels()
    row = ResultRow("seq1", 100.0, (0.0, 0.0, 0.0), None)
    with pytest.raises(ValueError, match=r"r.csv:3: duplicate of row 2"):
        score_results([row, row], labels, where="r.csv")
    with pytest.raises(ValueError, match=r"r.csv:2: no Position"):
        score_results([ResultRow("seq1", 100.0, None, None)], labels, where="r.csv")
    with pytest.raises(ValueError, match=r"l.csv:2: no Position"):
        labels_of_rows([ResultRow("seq1", 1.0, None, None)], "l.csv")


def test_a_sequence_answered_once_fills_every_label_with_that_answer():
    labels = {"seq1": _labels()["seq1"]}
    t = labels["seq1"].t
    s = score_results([ResultRow("seq1", float(t[2]), (2.0, 0.0, 10.0), None)], labels)
    x_err = np.array([2.0, 1.0, 0.0, 1.0, 2.0, 3.0])
    assert s["answered"] == 1 and s["all_labels"]["count"] == 6
    assert s["all_labels"]["rmse_m"]["x"] == pytest.approx(np.sqrt(np.mean(x_err**2)), abs=1e-12)
