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
    no_class, nan = np.full(n, -1), np.full(n, np.nan)
    detail = Answers(["seq1"] * n, t, np.zeros((n, 3)), np.ones((n, 3)), src, np.zeros(n, np.int64), gap, nan3,
                     nan3, np.zeros(n, bool), np.zeros(n, bool), no_class, nan, no_class, nan)  # fmt: skip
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


def _class_labels():
    labels = _labels()
    return {
        "seq1": Labels(labels["seq1"].t, labels["seq1"].position, np.full(6, 3)),
        "seq2": Labels(labels["seq2"].t, labels["seq2"].position, np.array([1, 1])),
    }


def test_classes_are_scored_over_every_label_blank_and_uncovered_ones_wrong():
    labels = _class_labels()
    t = labels["seq1"].t
    # answers at labels 0, 1 and 4 with classes 3, blank, 2; none for seq2
    rows = [ResultRow("seq1", float(t[i]), (float(i), 0.0, 10.0), c) for i, c in ((0, 3), (1, None), (4, 2))]
    s = score_results(rows, labels)
    c = s["classification"]
    # filled as positions: label 0 <- 3 (right), 1 and 2 <- blank, 3, 4, 5 <- 2; seq2's two labels: no answer
    assert (c["count"], c["correct"], c["blank"], c["uncovered"]) == (8, 1, 2, 2)
    assert c["accuracy"] == pytest.approx(1 / 8)
    assert c["classes"] == [1, 2, 3]  # the truth's and the answers'
    assert c["confusion"] == [[0, 0, 0], [0, 0, 0], [0, 3, 1]] and c["no_class"] == [2, 0, 2]
    assert c["per_class"]["2"] == {
        "name": "m300",
        "support": 0,
        "predicted": 3,
        "precision": 0.0,
        "recall": None,
    }
    assert c["per_class"]["3"]["recall"] == pytest.approx(1 / 6)
    bins = {b["lo_m"]: (b["count"], b["accuracy"]) for b in c["range_bins"]}  # seq2 at 1.7 m, seq1 at 10-11 m
    assert bins[0.0] == (2, 0.0) and bins[10.0] == (6, pytest.approx(1 / 6))
    assert s["all_labels"]["count"] == 6  # the position score is unchanged: seq2 stays uncovered there
    # per flight, its most frequent answer: seq1's is 2 (three labels), seq2's none
    assert (c["sequences"]["count"], c["sequences"]["correct"]) == (2, 0)
    rows = [ResultRow("seq1", float(t[i]), (float(i), 0.0, 10.0), 3 if i < 5 else 2) for i in range(6)]
    flights = score_results(rows, labels)["classification"]["sequences"]
    assert (flights["count"], flights["correct"]) == (2, 1) and flights["confusion"][2] == [0, 0, 1]


def test_without_classes_on_either_side_the_class_part_is_null():
    t = _labels()["seq1"].t
    blank = [ResultRow("seq1", float(t[0]), (0.0, 0.0, 10.0), None)]
    assert score_results(blank, _class_labels())["classification"] is None
    answered = [ResultRow("seq1", float(t[0]), (0.0, 0.0, 10.0), 3)]
    assert score_results(answered, _labels())["classification"] is None
    unknown = {"seq1": Labels(t, _labels()["seq1"].position, np.full(6, -1))}
    assert score_results(answered, unknown)["classification"] is None


def test_label_classes_come_from_the_labels_csv_and_the_class_files(tmp_path):
    from prinet.data import files
    from prinet.data.mmaud import open_dataset
    from prinet.score import labels_of_dataset

    rows = [ResultRow("s", 2.0, (0.0, 0.0, 1.0), None), ResultRow("s", 1.0, (0.0, 0.0, 1.0), 2)]
    np.testing.assert_array_equal(labels_of_rows(rows, "l.csv")["s"].class_id, [2, -1])  # sorted by time
    assert labels_of_rows(rows[:1], "l.csv")["s"].class_id is None
    seq = tmp_path / "train" / "seq0001"
    for folder in (seq / "ground_truth", seq / "class", tmp_path / "train" / "seq0002" / "ground_truth"):
        folder.mkdir(parents=True)
    for k, stamp in enumerate(("100.0", "100.5", "101.0")):
        files.write_npy(seq / "ground_truth" / f"{stamp}.npy", np.array([0.0, 0.0, float(k)]))
        if k != 1:  # the middle label has no class file
            files.write_npy(seq / "class" / f"{stamp}.npy", np.array([5]))
    files.write_npy(tmp_path / "train" / "seq0002" / "ground_truth" / "100.0.npy", np.zeros(3))
    labels = labels_of_dataset(open_dataset(tmp_path))
    np.testing.assert_array_equal(labels["seq0001"].class_id, [5, -1, 5])
    assert labels["seq0002"].class_id is None


def test_the_score_command_writes_the_class_part_and_its_confusion_png(tmp_path, capsys):
    import json

    from prinet.cli import main
    from prinet.data.results import write_results_csv

    t = _labels()["seq1"].t
    truth = [ResultRow("seq1", float(x), (float(i), 0.0, 10.0), 0 if i < 3 else 3) for i, x in enumerate(t)]
    write_results_csv(tmp_path / "labels.csv", truth)
    answers = [ResultRow("seq1", float(x), (float(i), 0.0, 10.0), 0) for i, x in enumerate(t)]
    write_results_csv(tmp_path / "r.csv", answers)
    assert (
        main(["score", "--results", str(tmp_path / "r.csv"), "--labels", str(tmp_path / "labels.csv")]) == 0
    )
    assert "class accuracy over every label [6]: 50.0 %" in capsys.readouterr().out
    score = json.loads((tmp_path / "r.score.json").read_text())
    assert score["classification"]["confusion"] == [[3, 0], [3, 0]]
    assert (tmp_path / "r.score_confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
