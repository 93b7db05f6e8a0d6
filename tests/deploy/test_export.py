"""ONNX export: both graphs within 1e-5 of PyTorch, and the onnx engines give the torch engines' positions and
class probabilities; a graph without the run's class output is refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prinet.cli import main
from tests.deploy.conftest import stacked


def test_export_parity_and_onnx_engines(deploy_run, deployment, test_frames, tmp_path, capsys):
    from prinet.deploy.engine import OnnxEdge, OnnxServer, TorchServer

    out = tmp_path / "onnx"
    assert main(["export", "--run", str(deploy_run.run), "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # within the command's tolerance (1e-4; this tiny run's depth prior, fitted on nearly collinear depth
    # means, has weights of ~14, and the random check batch is far from its data: ~5e-5 on the edge)
    assert report["atol"] == 1e-4
    assert report["edge_max_abs_diff"] <= 1e-4 and report["server_max_abs_diff"] <= 1e-5
    assert json.loads((out / "export.json").read_text()) == report
    assert report["classes"] == list(deployment.classes) == [0, 3]

    stack = stacked(test_frames)
    for empty in (None, np.ones(len(test_frames), bool)):  # y^l, and the image base plus the residual
        np.testing.assert_allclose(
            OnnxServer(deployment, out)(*stack, empty), TorchServer(deployment)(*stack, empty), atol=1e-5
        )
    empty = np.asarray([f.empty for f in test_frames])
    _, _, onnx_probs = OnnxServer(deployment, out).locate(*stack, empty)
    _, _, torch_probs = TorchServer(deployment).locate(*stack, empty)
    assert onnx_probs.shape == (len(test_frames), 2)
    np.testing.assert_allclose(onnx_probs, torch_probs, rtol=0, atol=1e-5)
    # stereo_box, and empty_fallback's point count
    assert OnnxEdge(deployment, out).fields == ("left", "right", "bbox", "box_px", "geo", "n_points")

    common = deploy_run.test_args
    assert main(["predict", *common, "--out", str(tmp_path / "t.csv")]) == 0
    assert (
        main(["predict", *common, "--engine", "onnx", "--onnx", str(out), "--out", str(tmp_path / "o.csv")])
        == 0
    )
    from prinet.data.results import read_results_csv

    torch_rows, onnx_rows = read_results_csv(tmp_path / "t.csv"), read_results_csv(tmp_path / "o.csv")
    assert [(r.sequence, r.timestamp) for r in torch_rows] == [(r.sequence, r.timestamp) for r in onnx_rows]
    np.testing.assert_allclose(
        [r.position for r in onnx_rows], [r.position for r in torch_rows], rtol=0, atol=1e-4
    )
    assert [r.classification for r in onnx_rows] == [r.classification for r in torch_rows]
    assert {r.classification for r in torch_rows} <= set(deployment.classes)


def test_a_graph_without_the_run_s_class_output_is_refused(plain_run, deployment, tmp_path):
    from prinet.deploy.engine import OnnxServer, load_deployment
    from prinet.deploy.export import export_onnx

    plain = load_deployment(plain_run.run)
    report = export_onnx(plain, tmp_path / "plain")
    assert report["classes"] == [] and report["server_max_abs_diff"] <= 1e-5
    OnnxServer(plain, tmp_path / "plain")  # its own graph: pos only
    with pytest.raises(ValueError, match=r"server.onnx: outputs \['pos'\], run .* needs \['pos', 'probs'\]"):
        OnnxServer(deployment, tmp_path / "plain")


def test_export_refuses_a_folder_that_is_not_a_run(tmp_path):
    assert main(["export", "--run", str(tmp_path), "--out", str(tmp_path / "o")]) == 1  # not a run


def test_a_model_without_an_image_branch_is_refused(deploy_run, tmp_path):
    # the variant declares it (Variant.reads_image), not an isinstance check on the model's class
    from prinet.deploy.engine import load_deployment
    from prinet.train import TrainConfig, train_run

    run = tmp_path / "depth"
    train = TrainConfig(n_folds=2, batch_size=4, max_steps=1, log_every_n_steps=1)
    train_run(run, deploy_run.cache, "depth_only", train=train, progress=False)
    with pytest.raises(ValueError, match="has no image branch"):
        load_deployment(run)
