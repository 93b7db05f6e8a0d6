"""Edge <-> server on loopback: parity per dtype, edge CSV == predict CSV == evaluate (positions and classes), a
run without classes, auth, kill/restart, SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from prinet.cli import main
from prinet.data.results import read_results_csv
from prinet.deploy.client import LatentClient
from prinet.deploy.codec import decode_reply, encode_request
from prinet.deploy.detail import read_detail_csv
from prinet.deploy.engine import TorchServer
from prinet.deploy.keys import client_keys, create_keys
from tests.deploy.conftest import looks_classes, request_reply, size_classes, stacked, thread_server

#: Largest position change (m) f16 / i8 latents may cause against f32 (ranges here are 5-40 m).
TOLERANCE_M = {"f32": 0.0, "f16": 1e-3, "i8": 0.05}


def served(address: str, frames, dtype: str, window: int, empty: bool = False) -> np.ndarray:
    """Positions of ``frames`` served at ``address`` (each sent as ``empty``: the residual's path, which reads z)."""
    with LatentClient(address, window=window, timeout_s=5.0) as client:
        for i, f in enumerate(frames):
            client.submit(i, encode_request(i, f.t, f.z, f.y_img, f.box, dtype, empty=empty))
        client.drain()
        assert client.resends == 0 and client.duplicates == 0
        return np.asarray([client.replies[i].pos for i in range(len(frames))], np.float32)


@pytest.mark.parametrize("dtype", ["f32", "f16", "i8"])
def test_server_equals_in_process_model(deployment, test_frames, dtype):
    # every frame sent as empty: the answer is then the image base plus the residual of z, which the dtype rounds;
    # at full residual trust, whatever this tiny run's validation views fitted (a trust of 0 would not read z)
    empty = np.ones(len(test_frames), bool)
    trust = deployment.loaded.model.regressor.trust
    fitted = trust.clone()
    trust.fill_(1.0)
    try:
        expected = TorchServer(deployment)(*stacked(test_frames), empty)  # all rows in one call
        with thread_server(deployment) as address:
            # batches of whatever arrived together
            got = served(address, test_frames, dtype, window=5, empty=True)
    finally:
        trust.copy_(fitted)
    if dtype == "f32":
        assert got.tobytes() == expected.tobytes()  # bit for bit
    else:
        err = np.abs(got - expected).max()
        assert 0 < err <= TOLERANCE_M[dtype]


def test_positions_equal_prinet_evaluate(deploy_run, deployment, test_frames):
    from prinet.preprocess.cache import Cache
    from prinet.train.evaluate import predict_m

    cache = Cache(deploy_run.cache)
    assert len(test_frames) == len(cache)  # the same frames survive preprocessing (same skips)
    assert np.array_equal([f.t for f in test_frames], cache.t)
    offline = predict_m(deployment.loaded, cache, np.arange(len(cache)))
    online = TorchServer(deployment)(*stacked(test_frames), [f.empty for f in test_frames])
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-4)  # float32 rounding of other batch sizes
    # the angle each frame's box spans, kept on the edge for its size: the cached box's, by hand
    bbox, cam = cache.read(np.arange(len(cache)), ("bbox",))["bbox"].astype(np.float64), cache.rectified_left
    angle = np.sqrt(bbox[:, 6] * cam.width * bbox[:, 7] * cam.height) / np.sqrt(cam.fx * cam.fy)
    np.testing.assert_allclose([f.angular_size for f in test_frames], angle, rtol=1e-6)


def test_read_ahead_threads_change_nothing(deploy_run, deployment):
    """Frames preprocessed in threads ahead of the encoder come out in order and bit-identical."""
    from prinet.data.mmaud import open_dataset
    from prinet.deploy.engine import TorchEdge
    from prinet.deploy.pipeline import EdgePipeline, select_samples

    ds = open_dataset(deploy_run.data)
    samples = select_samples(ds, deployment)
    encoder = TorchEdge(deployment)  # one encoder, one torch thread setting for both passes
    serial = list(EdgePipeline(deployment, ds.calib, encoder, read_ahead=0).frames(samples))
    ahead = list(EdgePipeline(deployment, ds.calib, encoder, read_ahead=3).frames(samples))
    assert len(serial) == len(ahead) > 3
    for a, b in zip(serial, ahead):
        assert (a.sequence, a.t) == (b.sequence, b.t)
        assert a.z.tobytes() == b.z.tobytes() and a.y_img.tobytes() == b.y_img.tobytes()


def test_edge_csv_equals_predict_csv(deploy_run, deployment, test_frames, tmp_path, capsys):
    """With the same (causal) track, the edge over the wire and predict in one process write the same bytes:
    positions and classes (the edge's from the server's v3 replies), and the side file's per-frame classes."""
    common = deploy_run.test_args
    assert main(["predict", *common, "--track", "causal", "--out", str(tmp_path / "p.csv")]) == 0
    with thread_server(deployment) as address:
        summary = tmp_path / "edge.json"
        argv = [
            "edge",
            *common,
            "--server",
            address,
            "--out",
            str(tmp_path / "e.csv"),
            "--summary",
            str(summary),
        ]
        assert main(argv) == 0
    assert (tmp_path / "e.csv").read_bytes() == (tmp_path / "p.csv").read_bytes()
    assert (tmp_path / "e.detail.csv").read_bytes() == (tmp_path / "p.detail.csv").read_bytes()
    rows = read_results_csv(tmp_path / "e.csv")
    s = json.loads(summary.read_text())
    assert len(rows) == sum(s["answers"].values()) >= s["frames"] > 3 and rows[0].sequence.startswith("seq")
    f = test_frames[0]  # a v2 request's size depends only on its dtype and seq
    sizes = [len(encode_request(i, f.t, f.z, f.y_img, f.box)) for i in range(s["frames"])]
    assert (
        s["bytes_per_frame"] == np.mean(sizes) < 185
    )  # f32, k = 32 + the class cue's 6, version 3 (v1: > 220)
    assert s["latency_p50_ms"] > 0 and s["rmse_m"]["mean"] > 0
    assert "bytes/frame on the wire" in capsys.readouterr().out
    assert main(["predict", *common, "--out", str(tmp_path / "p.csv")]) == 1  # exists: refused
    check_causal_classes(deployment, test_frames, read_detail_csv(tmp_path / "e.detail.csv"))
    assert [r.classification for r in rows] == read_detail_csv(tmp_path / "e.detail.csv").class_id.tolist()


def check_causal_classes(deployment, frames, detail) -> None:
    """Each answer's class is its flight's running size decision up to it (:func:`size_classes`; before the first
    frame, the first frame's), and before any frame with a LiDAR point the running mean of the frame
    probabilities (computed here, not by :mod:`prinet.track.classes`); each frame's own class is its size's,
    or where it has no point the in-process server part's; each of them times the crop classifier's reading,
    which the edge computed beside the encoder: the frame's own, and over the flight the geometric mean of the
    crops' probabilities up to it times the shade's evidence of the mean cues up to it."""

    def times(p, q):
        out = p * q
        return out / out.sum(axis=1, keepdims=True)

    classes = np.asarray(deployment.classes)
    shade = deployment.crop_classifier.shade  # the run reads the shade
    assert shade is not None and shade.weight > 0 and np.isfinite(np.stack([f.shade for f in frames])).all()
    own_looks, running_looks = looks_classes(deployment, frames)
    pos, _, probs = TorchServer(deployment).locate(*stacked(frames), [f.empty for f in frames])
    assert classes.size >= 2 and probs.shape == (len(frames), classes.size)
    own_size, running_size = size_classes(deployment, frames, pos)
    assert np.isfinite(running_size).all(axis=1).sum() > len(frames) // 2  # the size decides most answers
    for name in set(detail.sequence):
        rows = np.flatnonzero(np.asarray(detail.sequence) == name)
        mine = [i for i, f in enumerate(frames) if f.sequence == name]  # in time order
        t_f = np.asarray([frames[i].t for i in mine])
        p, lit = probs[mine].astype(np.float64), ~np.asarray([frames[i].empty for i in mine])
        running = np.asarray(
            [
                (p[: i + 1][lit[: i + 1]] if lit[: i + 1].any() else p[: i + 1]).mean(axis=0)
                for i in range(len(p))
            ]
        )  # (n, C)
        sized = np.isfinite(running_size[mine]).all(axis=1)
        running[sized] = running_size[mine][sized]
        running = times(running, np.exp(running_looks[mine]))
        decided, prob = running.argmax(axis=1), running.max(axis=1)
        upto = np.maximum(np.searchsorted(t_f, detail.t[rows] + 1e-4, side="right"), 1) - 1
        assert detail.class_id[rows].tolist() == classes[decided[upto]].tolist()
        np.testing.assert_allclose(detail.class_prob[rows], prob[upto], rtol=1e-9)
        framed = rows[np.isfinite(detail.frame_position[rows]).all(axis=1)]  # the answers a frame gave
        assert framed.size and (detail.frame_class[np.setdiff1d(rows, framed)] == -1).all()
        at = [mine[int(np.abs(t_f - t).argmin())] for t in detail.t[framed]]
        own = times(
            np.where(lit[[mine.index(i) for i in at]][:, None], own_size[at], probs[at]),
            np.exp(own_looks[at]),
        )
        assert detail.frame_class[framed].tolist() == classes[own.argmax(axis=1)].tolist()
        np.testing.assert_allclose(detail.frame_class_prob[framed], own.max(axis=1), rtol=1e-9)


def test_a_run_without_classes_leaves_the_column_blank(plain_run, deploy_run, test_frames, tmp_path, capsys):
    """A run without a class head: predict and the edge write the same CSV with a blank Classification, its v3
    replies carry class -1, a v1 client gets its position; an edge whose run has classes is refused by its server
    (its z carries the class cue: 6 values more than the plain run's k)."""
    from prinet.deploy.engine import load_deployment

    plain = load_deployment(plain_run.run)
    _ = plain.sigma  # calibrated here, not at the server thread's first request
    assert plain.classes == ()
    common = plain_run.test_args
    assert main(["predict", *common, "--track", "causal", "--out", str(tmp_path / "p.csv")]) == 0
    f = test_frames[0]
    with thread_server(plain) as address:
        assert main(["edge", *common, "--server", address, "--out", str(tmp_path / "e.csv")]) == 0
        z = f.z[: plain.k]  # a frame of the classes run, less its class cue: a latent of the plain run's size
        v1 = decode_reply(request_reply(address, encode_request(1, f.t, z, f.y_img, f.box, version=1)))
        v3 = decode_reply(request_reply(address, encode_request(2, f.t, z, f.y_img, f.box)))
        capsys.readouterr()
        argv = ["edge", *deploy_run.test_args, "--server", address, "--out", str(tmp_path / "x.csv")]
        assert main(argv) == 1  # the classes run's edge at the plain run's server
    assert "request 0 refused: blob: expected 148 bytes (z 32 x f32" in capsys.readouterr().err
    assert (tmp_path / "e.csv").read_bytes() == (tmp_path / "p.csv").read_bytes()
    assert (tmp_path / "e.detail.csv").read_bytes() == (tmp_path / "p.detail.csv").read_bytes()
    rows = read_results_csv(tmp_path / "e.csv")
    assert len(rows) > 3 and all(r.classification is None for r in rows)
    assert all(line.endswith(",") for line in (tmp_path / "e.csv").read_text().splitlines()[1:])
    detail = read_detail_csv(tmp_path / "e.detail.csv")
    assert (detail.class_id == -1).all() and np.isnan(detail.frame_class_prob).all()
    expected = TorchServer(plain)(f.z[None], f.y_img[None], f.box[None])[0]
    assert v1.ok and np.asarray(v1.pos, np.float32).tobytes() == expected.tobytes()
    assert (v3.version, v3.class_id, v3.probs) == (3, -1, ())


def test_auth_keyless_client_gets_no_answer(deployment, test_frames, tmp_path):
    create_keys(tmp_path / "keys")
    f = test_frames[0]
    message = encode_request(3, f.t, f.z, f.y_img, f.box)
    with thread_server(deployment, auth_dir=tmp_path / "keys") as address:
        assert request_reply(address, message, timeout_s=1.5) is None
        stranger = zmq.curve_keypair()  # a key pair the server does not know
        _, _, server_public = client_keys(tmp_path / "keys")
        assert request_reply(address, message, 1.5, curve=(*stranger, server_public)) is None
        reply = request_reply(address, message, curve=client_keys(tmp_path / "keys"))
    assert reply is not None and decode_reply(reply).ok


def test_a_client_the_server_refuses_gives_up_after_its_retries(deployment, test_frames, tmp_path):
    """Keys of another deployment: the server refuses the handshake, no reply comes, and the client stops after
    its retries (each a reconnect) with an error naming the server, instead of waiting for ever."""
    create_keys(tmp_path / "keys")
    create_keys(tmp_path / "other")
    f = test_frames[0]
    message = encode_request(3, f.t, f.z, f.y_img, f.box)
    with thread_server(deployment, auth_dir=tmp_path / "keys") as address:
        client = LatentClient(address, timeout_s=0.3, retries=2, auth_dir=tmp_path / "other")
        start = time.perf_counter()
        with client, pytest.raises(OSError, match=rf"--server {address}: no reply for 1 requests after 2"):
            client.submit(0, message)
            for _ in range(10):
                client.wait()
        assert time.perf_counter() - start < 5.0 and client.resends == 2 and not client.replies


def start_server(run: Path, address: str, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd() / "src"), str(Path.cwd())])}
    return subprocess.Popen(
        [sys.executable, "-m", "prinet.cli", "serve", "--run", str(run), "--bind", address, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )


def wait_ready(proc: subprocess.Popen, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    line = proc.stdout.readline()  # the ready line (or EOF when it failed)
    assert time.monotonic() < deadline and line, f"server did not start: {proc.stderr.read()[-500:]}"
    return json.loads(line)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)


def free_address() -> str:
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.ROUTER)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    sock.close(linger=0)
    return f"tcp://127.0.0.1:{port}"


def test_server_killed_and_restarted_mid_stream_loses_no_frame(deploy_run, deployment, test_frames):
    address = free_address()
    expected = TorchServer(deployment)(*stacked(test_frames))
    first = start_server(deploy_run.run, address)
    second = None
    try:
        wait_ready(first)
        with LatentClient(address, window=4, timeout_s=1.0, retries=60) as client:
            for i, f in enumerate(test_frames):
                if i == len(test_frames) // 3:
                    client.drain()
                    os.killpg(first.pid, signal.SIGKILL)  # killed, not stopped: its queue is lost
                    first.wait(10)
                if i == len(test_frames) // 3 + 3:  # requests sent to no one meanwhile
                    second = start_server(deploy_run.run, address)
                    wait_ready(second)
                client.submit(i, encode_request(i, f.t, f.z, f.y_img, f.box))
            client.drain()
            assert client.resends >= 1
            got = np.asarray([client.replies[i].pos for i in range(len(test_frames))], np.float32)
        assert sorted(client.replies) == list(range(len(test_frames)))  # every frame, each once
        assert got.tobytes() == expected.tobytes()
        second.send_signal(signal.SIGTERM)  # clean shutdown: the statistics line, then exit 143
        assert second.wait(15) == 143
        err = second.stderr.read()
        assert "stopped: served" in err and "stopped by SIGTERM; every request received was answered" in err
    finally:
        stop(first)
        if second is not None:
            stop(second)


@pytest.mark.slow
def test_workers_behind_one_address(deploy_run, deployment, test_frames):
    address = free_address()
    expected = TorchServer(deployment)(*stacked(test_frames))
    proc = start_server(deploy_run.run, address, "--workers", "2")
    try:
        assert wait_ready(proc)["workers"] == 2
        for _ in range(3):  # new identities: spread over the workers
            assert served(address, test_frames, "f32", window=6).tobytes() == expected.tobytes()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 130
    finally:
        stop(proc)


def test_the_edge_s_crop_probabilities_are_the_evaluation_s(deploy_run, deployment):
    """The edge runs the run's crop classifier on the crops it cut itself: those of the cache, so its
    probabilities are what an evaluation reads (to float rounding: one frame against a batch). At the weight 1
    here, whatever the tiny run fitted (0 would make every answer uniform)."""
    from prinet.data.mmaud import open_dataset
    from prinet.deploy.engine import TorchEdge
    from prinet.deploy.pipeline import EdgePipeline, select_samples
    from prinet.preprocess.cache import Cache
    from prinet.train.crop_class import crop_cues, crop_probs

    net = deployment.crop_classifier
    fitted = float(net.temperature)
    net.temperature.fill_(1.0)
    try:
        ds = open_dataset(deploy_run.data)
        pipeline = EdgePipeline(deployment, ds.calib, TorchEdge(deployment))
        frames = list(pipeline.frames(select_samples(ds, deployment)))
        cache = Cache(deploy_run.cache)
        names = [s.rsplit("/", 1)[-1] for s in cache.sequences.astype(str)]
        index = {(n, round(float(t), 6)): i for i, (n, t) in enumerate(zip(names, cache.t))}
        rows = np.asarray([index[(f.sequence, round(f.t, 6))] for f in frames])
        expected = crop_probs(net, cache, rows, parts=("crops",))
        looks, _ = crop_cues(net, cache, rows)
    finally:
        net.temperature.fill_(fitted)
    assert expected.max() > 0.26  # not uniform: the test can fail
    np.testing.assert_allclose(np.stack([f.appearance for f in frames]), expected, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.stack([f.shade for f in frames]), looks.shade, rtol=1e-5, atol=1e-6)
