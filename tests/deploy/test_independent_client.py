"""A client written from docs/wire-format.md alone (msgpack + pyzmq + numpy; nothing of prinet.deploy in the
client), asking a live server with REQ and DEALER sockets in every dtype."""

from __future__ import annotations

import msgpack
import numpy as np
import zmq

from tests.deploy.conftest import thread_server


def doc_request(seq, t, z, y_img, box, dtype):
    """The request map exactly as the page's table and quantisation rules describe it."""
    z = np.asarray(z, "<f4")
    req = {"v": 1, "seq": seq, "t": float(t), "k": len(z), "dtype": dtype}
    if dtype == "f32":
        req["z"] = z.tobytes()
    elif dtype == "f16":
        req["z"] = z.astype("<f2").tobytes()
    else:
        scale = float(np.abs(z).max() / 127) or 1.0
        req["scale"] = scale
        req["z"] = np.clip(np.rint(z / scale), -127, 127).astype("i1").tobytes()
    req["y_img"] = [float(v) for v in y_img]
    req["box"] = [float(v) for v in box]
    return msgpack.packb(req)


def ask(address, messages, kind):
    ctx = zmq.Context.instance()
    sock = ctx.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(address)
    replies = []
    try:
        if kind == zmq.REQ:
            for m in messages:
                sock.send(m)
                assert sock.poll(5000)
                replies.append(msgpack.unpackb(sock.recv()))
        else:
            for m in messages:
                sock.send(m)
            while len(replies) < len(messages) and sock.poll(5000):
                replies.append(msgpack.unpackb(sock.recv()))
    finally:
        sock.close(linger=0)
    return replies


def test_client_from_the_doc_gets_correct_answers(deployment, test_frames):
    from prinet.deploy.engine import TorchServer

    frames = test_frames[:6]
    stack = [np.stack([getattr(f, a) for f in frames]) for a in ("z", "y_img", "box")]
    expected = TorchServer(deployment)(*stack)
    with thread_server(deployment) as address:
        for kind in (zmq.REQ, zmq.DEALER):
            for dtype, atol in (("f32", 0.0), ("f16", 1e-3), ("i8", 0.05)):
                msgs = [doc_request(i, f.t, f.z, f.y_img, f.box, dtype) for i, f in enumerate(frames)]
                replies = ask(address, msgs, kind)
                assert [r["seq"] for r in replies] == list(range(len(frames)))
                assert all(r["ok"] is True and r["v"] == 1 for r in replies)
                pos = np.asarray([r["pos"] for r in replies], np.float32)
                if atol == 0:
                    assert pos.tobytes() == expected.tobytes()
                else:
                    np.testing.assert_allclose(pos, expected, rtol=0, atol=atol)
        bad = msgpack.packb(
            {
                "v": 1,
                "seq": 5,
                "t": 0.0,
                "k": 16,
                "dtype": "f32",
                "z": b"\0" * 64,
                "y_img": [0, 0, 0],
                "box": [0.5, 0.5],
            }
        )
        (err,) = ask(address, [bad], zmq.DEALER)
    assert err["ok"] is False and err["seq"] == 5 and err["error"].startswith(f"k: expected {deployment.k}")
