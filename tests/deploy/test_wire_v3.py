"""Wire version 3: version 2's request under v = 3, the reply's class (its id and every class's probability),
the reply sizes per version, every validation rule, and a server of a run with classes that answers version-1
and version-2 clients exactly as before."""

from __future__ import annotations

import re
from pathlib import Path

import msgpack
import numpy as np
import pytest

from prinet.deploy.client import LatentClient
from prinet.deploy.codec import (
    DTYPES,
    WireError,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
    wire_version,
)
from prinet.deploy.server import handle_messages
from tests.deploy.conftest import request_reply, stacked, thread_server
from tests.deploy.test_codec import fake_engine, latent

K = 32
CLASSES = (0, 3, 5)  # class ids, not head indices: the reply carries CLASSES[argmax]
Y_IMG, BOX = np.array([1.5, -2.0, 30.0], np.float32), np.array([0.5, 0.25], np.float32)
SIGMA = np.array([0.25, 0.25, 0.5], np.float32)
#: docs/wire-format.md's version-3 examples: classes (0, 1, 2, 3), seq 65535; and a run without a class head.
EXAMPLE_PROBS = np.array([0.0625, 0.125, 0.75, 0.0625], np.float32)
EXAMPLE_HEX = (
    "9403cdffffc4280000c03f000000c00000f0410000803e0000803e0000003f0000803d0000003e0000403f0000803d02"
)
EXAMPLE_NO_CLASS_HEX = "9403cdffffc4180000c03f000000c00000f0410000803e0000803e0000003fff"
DOC = Path(__file__).resolve().parents[2] / "docs" / "wire-format.md"


def class_engine(z, y_img, box, empty):
    """``fake_engine`` with a class head: probabilities softmax(z[:, 3:6]) over :data:`CLASSES`.
    Shapes: -> pos, sigma (B, 3), probs (B, 3) float32."""
    pos, sigma, _ = fake_engine(z, y_img, box, empty)
    logits = z[:, 3:6].astype(np.float64)
    e = np.exp(logits - logits.max(axis=1, keepdims=True))
    return pos, sigma, (e / e.sum(axis=1, keepdims=True)).astype(np.float32)


def request(seq: int = 1, dtype: str = "i8", empty: bool = False, version: int = 3, z=None) -> bytes:
    return encode_request(seq, 0.0, latent(2) if z is None else z, Y_IMG, BOX, dtype, empty, version)


@pytest.mark.parametrize("empty", [False, True])
@pytest.mark.parametrize("dtype", list(DTYPES))
def test_the_request_is_version_2s_under_version_3(dtype, empty):
    v2, v3 = request(70_000, dtype, empty, 2), request(70_000, dtype, empty, 3)
    assert v3[0] == v2[0] == 0x94 and (v2[1], v3[1]) == (2, 3) and v3[2:] == v2[2:]
    a, b = decode_request(v2, K), decode_request(v3, K)
    assert (b.version, a.version) == (3, 2) and b.z.tobytes() == a.z.tobytes()
    assert (b.seq, b.t, b.dtype, b.y_img, b.box, b.empty) == (a.seq, a.t, a.dtype, a.y_img, a.box, a.empty)
    assert request(5) == encode_request(5, 0.0, latent(2), Y_IMG, BOX, "i8")  # the default version is 3


def test_replies_round_trip_with_and_without_a_class_head():
    probs = np.array([0.2, 0.7, 0.1], np.float32)
    reply = decode_reply(encode_reply(65_537, Y_IMG, SIGMA, 3, 3, probs))
    assert (reply.seq, reply.ok, reply.version, reply.class_id) == (1, True, 3, 3)
    assert np.asarray(reply.probs, np.float32).tobytes() == probs.tobytes()
    assert reply.class_prob == float(np.float32(0.7)) and reply.sigma == tuple(map(float, SIGMA))
    plain = decode_reply(encode_reply(7, Y_IMG, SIGMA, 3))
    assert (plain.class_id, plain.probs, plain.class_prob) == (-1, (), None)
    old = decode_reply(encode_reply(7, Y_IMG, SIGMA, 2))
    assert (old.class_id, old.probs) == (None, None)
    for version in (1, 2):
        with pytest.raises(ValueError, match=f"^class: version {version} cannot carry it"):
            encode_reply(7, Y_IMG, None if version == 1 else SIGMA, version, 3, probs)
    with pytest.raises(ValueError, match="^class_id: expected -1 exactly when there are no probs"):
        encode_reply(7, Y_IMG, SIGMA, 3, -1, probs)


def test_the_documented_examples_are_what_prinet_sends():
    reply = encode_reply(65_535, Y_IMG, SIGMA, 3, 2, EXAMPLE_PROBS)
    assert len(reply) == 48 and reply.hex() == EXAMPLE_HEX
    plain = encode_reply(65_535, Y_IMG, SIGMA, 3)
    assert len(plain) == 32 and plain.hex() == EXAMPLE_NO_CLASS_HEX
    doc = re.sub(r"\s", "", DOC.read_text())
    assert EXAMPLE_HEX in doc and EXAMPLE_NO_CLASS_HEX in doc


def test_sizes_per_version():
    """Whole replies at seq < 128 / 128-255 / 256-65535: v3 is v2 plus 1 byte for the class id and 4 per class;
    the request costs what v2's does."""
    seqs = (0, 128, 65_535)

    def sizes(version, classes=0):
        probs = np.full(classes, 1 / classes, np.float32) if classes else None
        sigma = None if version == 1 else SIGMA
        return [len(encode_reply(s, Y_IMG, sigma, version, 0 if classes else -1, probs)) for s in seqs]

    assert sizes(1) == [33, 34, 35] and sizes(2) == [29, 30, 31] and sizes(3) == [30, 31, 32]
    assert {c: sizes(3, c) for c in (2, 4, 6)} == {2: [38, 39, 40], 4: [46, 47, 48], 6: [54, 55, 56]}
    for d in DTYPES:
        assert [len(request(s, d, True, 3)) for s in seqs] == [len(request(s, d, True, 2)) for s in seqs]
    assert [len(request(s, "i8", True, 3)) for s in seqs] == [62, 63, 64]


def _body(n_probs: int = 3, probs=(0.2, 0.7, 0.1)) -> bytes:
    return np.r_[Y_IMG, SIGMA, probs[:n_probs]].astype("<f4").tobytes()


BAD_REPLIES = {  # field named -> replies, each breaking one rule
    "message": [[3, 1, _body()], [3, 1, _body(), 3, 0]],
    "reply": [[3, 1, _body()[:-1], 3], [3, 1, _body()[:20], -1], [3, 1, "oops", 3], [3, None, _body(), 3]]
    + [[3, 1, np.r_[Y_IMG, -SIGMA].astype("<f4").tobytes(), -1], [3, 1, _body(3, (0.5, 0.5, np.nan)), 0]],
    "class_id": [[3, 1, _body(), -1], [3, 1, _body(0), 0], [3, 1, _body(), -2], [3, 1, _body(), "3"]]
    + [[3, 1, _body(), True], [3, 1, _body(), 3.0]],
    "probs": [[3, 1, _body(3, (0.2, 0.7, 0.2)), 3], [3, 1, _body(3, (1.2, -0.1, -0.1)), 0]],
}
REPLY_CASES = [(field, i, obj) for field, objs in BAD_REPLIES.items() for i, obj in enumerate(objs)]


@pytest.mark.parametrize("field,i,obj", REPLY_CASES, ids=[f"{f}-{i}" for f, i, _ in REPLY_CASES])
def test_each_bad_reply_field_is_named(field, i, obj):
    with pytest.raises(WireError, match=f"^{field}: ") as info:
        decode_reply(msgpack.packb(obj))
    assert "\n" not in str(info.value) and info.value.version == 3


BAD_REQUESTS = {  # version 2's rules, answered in version 3
    "message": [[3, 1, 2], [3, 1, 2, b"", 0]],
    "seq": [[3, 65_536, 2, b""], [3, "1", 2, b""]],
    "flags": [[3, 1, 0x20, b""], [3, 1, 3, b""]],
    "blob": [[3, 1, 2, msgpack.unpackb(request())[3][:-1]], [3, 1, 2, "text"]],
}
REQUEST_CASES = [(field, obj) for field, objs in BAD_REQUESTS.items() for obj in objs]


@pytest.mark.parametrize(
    "field,obj", REQUEST_CASES, ids=[f"{f}-{i}" for i, (f, _) in enumerate(REQUEST_CASES)]
)
def test_a_malformed_v3_request_is_named_in_v3(field, obj):
    with pytest.raises(WireError, match=f"^{field}: ") as info:
        decode_request(msgpack.packb(obj), K)
    assert info.value.version == 3


def test_an_unreadable_v3_request_is_answered_in_v3():
    truncated = request()[:-5]
    assert wire_version(truncated) == 3  # its first two bytes: a fixarray, then the fixint 3
    with pytest.raises(WireError, match="^message: not one msgpack value") as info:
        decode_request(truncated, K)
    assert info.value.version == 3
    assert wire_version(request(version=2)[:-5]) == 2 and wire_version(b"\x90") == 2


def _mixed_batch():
    z = [latent(i) for i in range(5)]
    return [
        encode_request(70_000, 1.0, z[0], Y_IMG, BOX, "f32", version=1),
        encode_request(70_001, 0.0, z[1], Y_IMG, BOX, "i8", empty=True, version=2),
        encode_request(70_002, 0.0, z[2], Y_IMG, BOX, "f16", empty=True, version=3),
        msgpack.packb([3, 9, 0x21, b""]),  # reserved flag: a v3 error
        encode_request(70_003, 0.0, z[3], Y_IMG, BOX, "f32", version=3),
        encode_request(70_004, 1.0, z[4], Y_IMG, BOX, "i8", version=1),
    ]


def test_a_server_with_classes_answers_v1_and_v2_as_before_and_v3_with_the_class():
    messages = [[b"id%d" % i, m] for i, m in enumerate(_mixed_batch())]
    with_classes, errors = handle_messages(class_engine, K, messages, classes=CLASSES)
    without, _ = handle_messages(fake_engine, K, messages)  # the same requests, a run without a class head
    assert errors == 1 and [r[0] for r in with_classes] == [b"id%d" % i for i in range(6)]
    for i in (0, 1, 5):  # versions 1 and 2: byte for byte what a server without classes sends
        assert with_classes[i] == without[i]
    got = [decode_reply(r[1]) for r in with_classes]
    assert [(r.version, r.ok) for r in got] == [
        (1, True),
        (2, True),
        (3, True),
        (3, False),
        (3, True),
        (1, True),
    ]
    assert got[3].error.startswith("flags: reserved") and got[3].seq == 9
    valid = [decode_request(m, K) for i, m in enumerate(_mixed_batch()) if i != 3]
    pos, sigma, probs = class_engine(
        np.stack([r.z for r in valid]),
        np.asarray([r.y_img for r in valid], np.float32),
        np.asarray([r.box for r in valid], np.float32),
        np.asarray([r.empty for r in valid]),
    )
    assert encode_reply(70_000, pos[0], version=1) == with_classes[0][1]  # unchanged v1 bytes
    assert encode_reply(70_001, pos[1], sigma[1], version=2) == with_classes[1][1]  # unchanged v2 bytes
    for reply, p in ((got[2], probs[2]), (got[4], probs[3])):
        assert (
            reply.class_id == CLASSES[int(p.argmax())]
            and np.asarray(reply.probs, np.float32).tobytes() == p.tobytes()
        )
    assert (got[2].class_id, got[4].class_id) == (3, 5)  # ids, not the head indices 1 and 2
    plain = [decode_reply(r[1]) for r in without]  # v3 from a run without a class head: class -1, no probs
    assert (plain[2].class_id, plain[2].probs, plain[4].class_id) == (-1, (), -1)


def test_the_engine_s_probabilities_are_checked():
    messages = [[b"a", encode_request(5, 1.0, latent(), Y_IMG, BOX, version=1)], [b"b", request(6)]]
    with pytest.raises(
        ValueError, match=r"^engine: expected probs \(2, 2\) for classes \[0, 3\], found \(2, 3\)"
    ):
        handle_messages(class_engine, K, messages, classes=(0, 3))
    with pytest.raises(ValueError, match=r"^engine: expected probs \(2, 3\)"):
        handle_messages(fake_engine, K, messages, classes=CLASSES)  # no probs from a run with classes

    def nan_probs(*inputs):
        pos, sigma, probs = class_engine(*inputs)
        return pos, sigma, probs * np.nan

    replies, errors = handle_messages(nan_probs, K, messages, classes=CLASSES)
    v1, v3 = (decode_reply(r[1]) for r in replies)
    assert (errors, v1.ok) == (1, True)  # only a v3 reply carries the probabilities
    assert (v3.ok, v3.seq, v3.error, v3.version) == (False, 6, "probs: not finite", 3)


def test_v1_v2_and_v3_clients_of_a_run_with_classes(deployment, test_frames):
    """A live server of the fixture's run (it has a class head): v1 and v2 clients get their positions as
    before, v3 clients the class too, equal to the in-process server part's; a malformed v3 message gets a v3
    error naming the field and the server lives on."""
    from prinet.deploy.engine import TorchServer

    assert deployment.classes  # the fixture's run has a class head (TrainConfig.class_steps)
    frames = test_frames
    empty = np.asarray([f.empty for f in frames])
    server = TorchServer(deployment)
    with thread_server(deployment) as address:
        replies = {}
        for version in (1, 2, 3):
            with LatentClient(address, window=5, timeout_s=5.0) as client:
                for i, f in enumerate(frames):
                    flag = bool(f.empty) and version > 1
                    client.submit(i, encode_request(i, f.t, f.z, f.y_img, f.box, "f32", flag, version))
                client.drain()
                replies[version] = [client.replies[i] for i in range(len(frames))]
        bad = request_reply(address, msgpack.packb([3, 4, 2, b"\0" * 5]))
        good = request_reply(address, encode_request(5, 0.0, frames[0].z, frames[0].y_img, frames[0].box))
    pos_v1 = server(*stacked(frames))  # a v1 request goes in as not empty
    pos, sigma, probs = server.locate(*stacked(frames), empty)
    got = {v: np.asarray([r.pos for r in rs], np.float32) for v, rs in replies.items()}
    assert got[1].tobytes() == pos_v1.tobytes()
    assert got[2].tobytes() == pos.tobytes() == got[3].tobytes()
    assert {r.class_id for r in replies[1] + replies[2]} == {None}
    assert [r.class_id for r in replies[3]] == [deployment.classes[i] for i in probs.argmax(axis=1)]
    assert np.asarray([r.probs for r in replies[3]], np.float32).tobytes() == probs.tobytes()
    error = decode_reply(bad)
    assert (error.ok, error.version, error.seq) == (False, 3, 4) and error.error.startswith("blob: expected")
    assert decode_reply(good).ok and decode_reply(good).class_id in deployment.classes
