"""Wire version 2: round trips, sizes (i8 at k = 32 in 64 bytes), every validation rule, mixed-version serving,
and the client's 16-bit seq matching through resends and duplicates."""

from __future__ import annotations

import re
import struct
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq

from prinet.deploy.client import LatentClient
from prinet.deploy.codec import (
    DTYPES,
    SEQ_MODULUS,
    WireError,
    decode_reply,
    decode_request,
    encode_error,
    encode_reply,
    encode_request,
)
from prinet.deploy.server import handle_messages
from tests.deploy.test_codec import fake_engine, fake_server, latent

K = 32
Y_IMG, BOX = np.array([1.5, -2.0, 30.0], np.float32), np.array([0.5, 0.25], np.float32)
#: The page's example: i8, k = 32, z_j = (j - 15.5) / 4, empty, seq 65535 (the widest seq), 64 bytes.
EXAMPLE_Z = (np.arange(K, dtype=np.float32) - 15.5) / 4
EXAMPLE_HEX = (
    "9402cdffff12c4388189919aa2aab2bac3cbd3dbe3ecf4fc040c141d252d353d464e565e666f777f"
    "e8f3f93c0000c03f000000c00000f0410000003f0000803e"
)
EXAMPLE_REPLY_HEX = "9302cdffffc4180000c03f000000c00000f0410000803e0000803e0000003f"
DOC = Path(__file__).resolve().parents[2] / "docs" / "wire-format.md"


def v2(seq: int = 1, dtype: str = "i8", empty: bool = False, z: np.ndarray | None = None) -> bytes:
    return encode_request(seq, 0.0, latent(2) if z is None else z, Y_IMG, BOX, dtype, empty, version=2)


def blob(dtype: str = "i8") -> bytes:
    return msgpack.unpackb(v2(dtype=dtype))[3]


@pytest.mark.parametrize("empty", [False, True])
@pytest.mark.parametrize("dtype", list(DTYPES))
def test_round_trip_per_dtype(dtype, empty):
    z = latent(1)
    req = decode_request(v2(70_000, dtype, empty, z), K)
    assert (req.seq, req.t, req.dtype, req.empty, req.version) == (
        70_000 - SEQ_MODULUS,
        None,
        dtype,
        empty,
        2,
    )
    assert (req.y_img, req.box) == (tuple(map(float, Y_IMG)), tuple(map(float, BOX)))  # float32, exact
    v1 = decode_request(encode_request(4, 1.0, z, Y_IMG, BOX, dtype, version=1), K)
    assert req.z.tobytes() == v1.z.tobytes()  # both versions carry the same quantised values
    if dtype == "f32":
        assert req.z.tobytes() == z.tobytes()
    else:
        bound = np.abs(z) * 2**-11 + 2**-24 if dtype == "f16" else np.abs(z).max() / 254 * (1 + 1e-6)
        assert np.all(np.abs(req.z - z) <= bound)


def test_replies_round_trip():
    pos, sigma = np.array([1.0, -2.5, 30.0], np.float32), np.array([0.1, 0.2, 0.4], np.float32)
    reply = decode_reply(encode_reply(65_537, pos, sigma, version=2))
    assert (reply.seq, reply.ok, reply.version) == (1, True, 2)
    assert np.asarray(reply.pos, np.float32).tobytes() == pos.tobytes()
    assert np.asarray(reply.sigma, np.float32).tobytes() == sigma.tobytes()
    err = decode_reply(encode_error(None, "flags: nope", version=2))
    assert (err.seq, err.ok, err.error, err.sigma, err.version) == (None, False, "flags: nope", None, 2)
    with pytest.raises(ValueError, match="sigma: required in version 2"):
        encode_reply(1, pos, version=2)


def test_the_documented_example_is_what_prinet_sends():
    msg = v2(65_535, "i8", True, EXAMPLE_Z)
    assert len(msg) == 64 and msg.hex() == EXAMPLE_HEX
    reply = encode_reply(65_535, Y_IMG, [0.25, 0.25, 0.5], version=2)
    assert len(reply) == 31 and reply.hex() == EXAMPLE_REPLY_HEX
    doc = re.sub(r"\s", "", DOC.read_text())
    assert EXAMPLE_HEX in doc and EXAMPLE_REPLY_HEX in doc


def doc_request(counter, z, y_img, box, dtype="i8", empty=False):
    """The request as docs/wire-format.md's version-2 example writes it (struct + msgpack, nothing of prinet)."""
    z = np.asarray(z, "<f4")
    if dtype == "f32":
        blob = z.tobytes()
    elif dtype == "f16":
        blob = z.astype("<f2").tobytes()
    else:
        scale = np.float32(np.abs(z).max() / np.float32(127)) or np.float32(1)
        blob = np.clip(np.rint(z / scale), -127, 127).astype("i1").tobytes() + struct.pack("<f", scale)
    blob += struct.pack("<5f", *y_img, *box)
    return msgpack.packb(
        [2, counter % 65536, {"f32": 0, "f16": 1, "i8": 2}[dtype] | (0x10 if empty else 0), blob]
    )


@pytest.mark.parametrize("dtype", list(DTYPES))
def test_the_documented_client_sends_the_same_bytes(dtype):
    for seq, empty, z in (
        (0, False, latent(5)),
        (300, True, np.zeros(K, np.float32)),
        (70_000, True, EXAMPLE_Z),
    ):
        assert doc_request(seq, z, Y_IMG, BOX, dtype, empty) == v2(seq, dtype, empty, z)


def test_sizes():
    """Whole messages at k = 32: v2 is v1 less 48 bytes; i8 stays within 64 at every 16-bit seq."""
    seqs = [0, 127, 128, 255, 256, 65_535, 65_536]
    sizes = {d: [len(v2(s, d, True)) for s in seqs] for d in DTYPES}
    assert sizes == {
        "f32": [154, 154, 155, 155, 156, 156, 154],
        "f16": [90, 90, 91, 91, 92, 92, 90],
        "i8": [62, 62, 63, 63, 64, 64, 62],  # seq wraps at 2^16: 65 536 costs what 0 does
    }
    assert max(len(v2(s, "i8")) for s in range(0, 2 * SEQ_MODULUS, 97)) <= 64
    v1 = [len(encode_request(128, 1706255000.5, latent(), Y_IMG, BOX, d, version=1)) for d in DTYPES]
    assert v1 == [203, 139, 117]
    assert [len(encode_reply(s, Y_IMG, Y_IMG, version=2)) for s in (0, 128, 65_535)] == [29, 30, 31]


BAD = {  # field named -> messages, each breaking one rule
    "message": [[2, 1, 2], [2, 1, 2, blob(), 0]],
    "v": [[1, 1, 2, blob()], ["2", 1, 2, blob()], [True, 1, 2, blob()], []],
    "seq": [[2, 65_536, 2, blob()], [2, 2**64 - 1, 2, blob()], [2, -1, 2, blob()], [2, "1", 2, blob()]]
    + [[2, 1.0, 2, blob()], [2, None, 2, blob()], [2, True, 2, blob()]],
    "flags": [[2, 1, f, blob()] for f in (3, 15, 0x20, 0x82, -1, 256, True, "2", 2.0, None)],
    "blob": [[2, 1, 2, blob()[:-1]], [2, 1, 2, blob() + b"\0"], [2, 1, 0, blob("i8")], [2, 1, 2, blob("f32")]]
    + [[2, 1, 2, blob().decode("latin-1")], [2, 1, 2, list(blob()[:8])], [2, 1, 2, None]],
}


def _with(dtype: str, at: int, value: bytes) -> list:
    """A valid request whose blob has ``value`` written at byte ``at`` (negative: from the end)."""
    b = bytearray(blob(dtype))
    b[at : at + len(value) or None] = value
    return [2, 1, {"f32": 0, "f16": 1, "i8": 2}[dtype], bytes(b)]


NAN, INF = np.array([np.nan], "<f4").tobytes(), np.array([np.inf], "<f4").tobytes()
BAD |= {
    "z": [_with("f32", 4 * 31, NAN), _with("f16", 0, np.array([np.inf], "<f2").tobytes())]
    + [_with("i8", K, np.array([3e38], "<f4").tobytes())],  # a finite scale that overflows z
    "scale": [_with("i8", K, v) for v in (NAN, INF, bytes(4), np.array([-1.0], "<f4").tobytes())],
    "y_img": [_with(d, -20, NAN) for d in DTYPES] + [_with("f32", -12, INF)],
    "box": [_with(d, -8, INF) for d in DTYPES] + [_with("f16", -4, NAN)],
}
CASES = [(field, i, obj) for field, objs in BAD.items() for i, obj in enumerate(objs)]


@pytest.mark.parametrize("field,i,obj", CASES, ids=[f"{f}-{i}" for f, i, _ in CASES])
def test_each_bad_field_is_named(field, i, obj):
    with pytest.raises(WireError, match=f"^{field}: ") as info:
        decode_request(msgpack.packb(obj), K)
    assert "\n" not in str(info.value) and info.value.version == 2
    readable = len(obj) > 1 and type(obj[1]) is int and 0 <= obj[1] < SEQ_MODULUS
    assert info.value.seq == (1 if readable else None)


def test_unknown_version_is_refused_by_name():
    pattern = r"^v: wire version 4 is not spoken here \(1: map, 2 and 3: array\)$"
    with pytest.raises(WireError, match=pattern) as info:
        decode_request(msgpack.packb([4, 1, 2, blob()]), K)
    assert (info.value.seq, info.value.version) == (1, 2)  # answered in the array form all array clients read
    with pytest.raises(WireError, match="^v: expected wire version 1 in a map") as info:
        decode_request(msgpack.packb({"v": 2, "seq": 4}), K)
    assert (info.value.seq, info.value.version) == (4, 1)
    with pytest.raises(WireError, match="^message: not one msgpack value") as info:
        decode_request(v2()[:-3], K)  # truncated: still answered in v2, the version its first byte says
    assert info.value.version == 2


def test_hostile_replies_are_refused():
    good = msgpack.unpackb(encode_reply(1, Y_IMG, Y_IMG, version=2))
    bad_sigma = np.r_[Y_IMG, 0.1, -0.1, 0.1].astype("<f4").tobytes()
    for obj in ([2, 1, good[2][:-1]], [2, None, good[2]], [2, 1, bad_sigma], [2, 1, 5], [2, "1", "err"]):
        with pytest.raises(WireError, match="^reply: "):
            decode_reply(msgpack.packb(obj))
    with pytest.raises(WireError, match="^message: expected an array of 3"):
        decode_reply(msgpack.packb([2, 1]))


class Recorder:
    """``fake_engine``, keeping what it was given."""

    def __init__(self, sigma_nan: bool = False) -> None:
        self.calls: list[tuple] = []
        self.sigma_nan = sigma_nan

    def __call__(self, z, y_img, box, empty):
        self.calls.append((z, y_img, box, empty))
        pos, sigma, probs = fake_engine(z, y_img, box, empty)
        return pos, sigma * np.nan if self.sigma_nan else sigma, probs


def test_server_answers_a_mixed_batch_each_in_its_version():
    z = [latent(i) for i in range(4)]
    messages = [
        encode_request(70_000, 1.0, z[0], Y_IMG, BOX, "f32", version=1),
        encode_request(70_001, 0.0, z[1], Y_IMG, BOX, "i8", empty=True, version=2),
        msgpack.packb([2, 9, 0x21, blob()]),  # reserved flag
        encode_request(70_002, 0.0, z[2], Y_IMG, BOX, "f16", version=2),
        b"\x81\xa1v\x07",  # a v1 map of the wrong version
        encode_request(70_003, 1.0, z[3], Y_IMG, BOX, "i8", version=1),
    ]
    engine = Recorder()
    replies, errors = handle_messages(engine, K, [[b"id%d" % i, m] for i, m in enumerate(messages)])
    assert errors == 2 and [r[0] for r in replies] == [b"id%d" % i for i in range(6)]
    got = [decode_reply(r[1]) for r in replies]
    assert [(r.version, r.seq, r.ok) for r in got] == [
        (1, 70_000, True),
        (2, 70_001 % SEQ_MODULUS, True),
        (2, 9, False),
        (2, 70_002 % SEQ_MODULUS, True),
        (1, None, False),
        (1, 70_003, True),
    ]
    assert got[2].error.startswith("flags: reserved") and got[4].error.startswith("v: ")
    ((zs, y_img, box, empty),) = engine.calls  # the valid four, in one batch
    assert empty.tolist() == [False, True, False, False] and zs.shape == (4, K)
    pos, sigma, _ = fake_engine(zs, y_img, box, empty)
    ok = [r for r in got if r.ok]
    assert np.asarray([r.pos for r in ok], np.float32).tobytes() == pos.tobytes()
    assert [r.sigma for r in ok] == [None, tuple(map(float, sigma[1])), tuple(map(float, sigma[2])), None]
    assert sigma[1].tolist() == [1.25, 2.25, 3.25] and sigma[2].tolist() == [0.25] * 3


def test_a_non_finite_sigma_fails_only_v2_requests():
    messages = [encode_request(5, 1.0, latent(), Y_IMG, BOX, version=1), v2(6)]
    replies, errors = handle_messages(Recorder(sigma_nan=True), K, [[b"a", m] for m in messages])
    v1, two = (decode_reply(r[1]) for r in replies)
    assert (errors, v1.ok, v1.version) == (1, True, 1)
    assert (two.ok, two.seq, two.error) == (False, 6, "sigma: expected 3 finite values >= 0")
    with pytest.raises(ValueError, match=r"^engine: expected pos and sigma \(1, 3\)"):
        handle_messages(lambda *a: (np.zeros((1, 3)), np.zeros(3), None), K, [[b"a", v2()]])


def test_client_maps_16_bit_seqs_back_over_the_wrap_with_v1_mixed_in():
    first = SEQ_MODULUS - 5
    seqs = list(range(first, first + 12))
    with fake_server() as address:
        with LatentClient(address, window=4, timeout_s=5.0) as client:
            for s in seqs:
                version, empty = (1, False) if s % 3 == 0 else (2, s % 2 == 1)
                client.submit(s, encode_request(s, 0.0, latent(s), Y_IMG, BOX, "f32", empty, version))
            client.drain()
    assert sorted(client.replies) == seqs and client.duplicates == client.resends == 0
    for s in seqs:
        reply = client.replies[s]
        empty = np.array([s % 3 != 0 and s % 2 == 1])  # v1 requests go in as not empty
        pos, sigma, _ = fake_engine(latent(s)[None], Y_IMG[None], BOX[None], empty)
        assert reply.seq == s and reply.version == (1 if s % 3 == 0 else 2)
        assert np.asarray(reply.pos, np.float32).tobytes() == pos[0].tobytes()
        assert reply.sigma == (None if s % 3 == 0 else tuple(map(float, sigma[0])))


def test_client_refuses_two_requests_in_flight_with_one_wire_seq():
    ctx = zmq.Context.instance()
    silent = ctx.socket(zmq.ROUTER)  # never answers
    port = silent.bind_to_random_port("tcp://127.0.0.1")
    try:
        with LatentClient(f"tcp://127.0.0.1:{port}", window=4) as client:
            client.submit(3, v2(3))
            client.submit(SEQ_MODULUS + 4, v2(SEQ_MODULUS + 4))
            client.submit(
                SEQ_MODULUS + 3, encode_request(SEQ_MODULUS + 3, 0.0, latent(), Y_IMG, BOX, version=1)
            )
            with pytest.raises(ValueError, match="wire seq of 3, still in flight"):
                client.submit(SEQ_MODULUS + 3 + SEQ_MODULUS, v2(2 * SEQ_MODULUS + 3))
            assert list(client.pending) == [3, SEQ_MODULUS + 4, SEQ_MODULUS + 3]
    finally:
        silent.close(linger=0)


def scripted_server(script):
    """A ROUTER in a thread that answers each request with ``script(n, frames)`` (a list of replies, each a
    multipart list; n counts the requests so far); returns (address, stop)."""
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    stop = threading.Event()

    def loop() -> None:
        n = 0
        try:
            while not stop.is_set():
                if sock.poll(20):
                    frames = sock.recv_multipart()
                    for reply in script(n, frames):
                        sock.send_multipart(reply)
                    n += 1
        finally:
            sock.close(linger=0)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return f"tcp://127.0.0.1:{port}", stop, thread


def test_client_resends_and_drops_duplicates_by_full_seq():
    """The first 3 requests go unanswered (the client reconnects and resends them), then each is answered
    twice; seqs cross the 16-bit wrap."""

    def script(n, frames):
        if n < 3:
            return []
        replies, _ = handle_messages(fake_engine, K, [frames])
        return replies * 2

    address, stop, thread = scripted_server(script)
    seqs = list(range(SEQ_MODULUS - 2, SEQ_MODULUS + 4))
    try:
        with LatentClient(address, window=3, timeout_s=0.5, retries=5) as client:
            for s in seqs:
                client.submit(s, v2(s, "f16", s % 2 == 0))
            client.drain()
            client.submit(seqs[-1] + 1, v2(seqs[-1] + 1))  # its reply comes after every duplicate before it
            client.drain()
    finally:
        stop.set()
        thread.join(5)
    assert client.resends == 1 and sorted(client.replies) == seqs + [seqs[-1] + 1]
    assert client.duplicates in (len(seqs), len(seqs) + 1)  # the sentinel's own copy may have come too
    for s in seqs:
        want = decode_request(v2(s, "f16", s % 2 == 0), K)
        pos, sigma, _ = fake_engine(want.z[None], Y_IMG[None], BOX[None], np.array([want.empty]))
        assert client.replies[s].seq == s
        assert np.asarray(client.replies[s].pos, np.float32).tobytes() == pos[0].tobytes()
        assert client.replies[s].sigma == tuple(map(float, sigma[0]))
