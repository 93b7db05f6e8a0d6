"""The v1 wire format: round trips per dtype, every validation rule, and 10 000 fuzzed messages (v1, v2, v3) at a
live server. Versions 2 and 3 on their own: test_wire_v2.py, test_wire_v3.py."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from prinet.deploy.codec import (
    DTYPES,
    MAX_MESSAGE_BYTES,
    WireError,
    decode_reply,
    decode_request,
    dequantize,
    encode_error,
    encode_reply,
    encode_request,
    quantize,
    wire_version,
)
from tests.deploy.conftest import request_reply, thread_server

K = 32


def latent(seed: int = 0, k: int = K) -> np.ndarray:
    return (np.random.default_rng(seed).normal(size=k) * 3).astype(np.float32)


def fake_engine(z, y_img, box, empty):
    """A stand-in server part that uses every input: pos = y_img + z[:3] + (box, 0), sigma 0.25 (+1, 2, 3 when
    empty), no class head. Shapes: z (B, k); y_img (B, 3); box (B, 2); empty (B,) -> pos, sigma (B, 3) float32,
    None."""
    pos = y_img + z[:, :3] + np.pad(box, ((0, 0), (0, 1)))
    sigma = 0.25 + empty[:, None] * np.array([1.0, 2.0, 3.0])
    return pos.astype(np.float32), sigma.astype(np.float32), None


def fake_server(engine=fake_engine, k: int = K):
    """``serve`` with a stand-in engine in a thread on a free loopback port (no model, no torch import)."""
    return thread_server(engine=engine, k=k)


def fields(dtype: str = "f32", seq: int = 7) -> dict:
    """A valid v1 request as a plain map (to mutate)."""
    msg = encode_request(seq, 1706255000.25, latent(), [1.0, 2.0, 3.0], [0.5, 0.25], dtype, version=1)
    return msgpack.unpackb(msg)


@pytest.mark.parametrize("dtype", list(DTYPES))
def test_round_trip_per_dtype(dtype):
    z = latent(1)
    req = decode_request(
        encode_request(12, 1706255000.123456, z, [1.5, -2.0, 3.25], [0.375, 0.625], dtype, version=1), K
    )
    assert (req.seq, req.t, req.dtype, req.y_img, req.box, req.empty, req.version) == (
        12,
        1706255000.123456,
        dtype,
        (1.5, -2.0, 3.25),
        (0.375, 0.625),
        False,
        1,
    )
    err = np.abs(req.z - z)
    if dtype == "f32":
        assert req.z.tobytes() == z.tobytes()  # bit for bit
    elif dtype == "f16":
        assert np.all(err <= np.abs(z) * 2**-11 + 2**-24)  # half precision: 11-bit significand
    else:
        scale = np.abs(z).max() / 127
        assert np.all(err <= scale / 2 * (1 + 1e-6)) and err.max() > 0


def test_i8_payload_and_scale():
    z = np.array([0.0, 1.27, -1.27, 0.5], np.float32)
    payload, scale = quantize(z, "i8")
    assert np.frombuffer(payload, np.int8).tolist() == [0, 127, -127, 50]
    assert scale == pytest.approx(0.01)
    assert dequantize(payload, "i8", scale).tolist() == pytest.approx([0, 1.27, -1.27, 0.5], abs=1e-7)
    zero_payload, zero_scale = quantize(np.zeros(4, np.float32), "i8")  # all zero: scale 1, not 0
    assert zero_scale == 1.0 and zero_payload == bytes(4)
    with pytest.raises(ValueError, match="f16 range"):
        quantize(np.array([1e6], np.float32), "f16")


def test_float32_values_travel_as_msgpack_float32_and_time_as_float64():
    msg = encode_request(0, 1706255000.123456, latent(), [1.1, 2.2, 3.3], [0.1, 0.2], "i8", version=1)
    back = msgpack.unpackb(msg)
    assert back["t"] == 1706255000.123456  # float 64
    assert back["y_img"] == [float(np.float32(v)) for v in (1.1, 2.2, 3.3)]  # float 32
    assert msg.count(b"\xca") >= 6  # y_img, box and scale as float 32 markers


def test_replies_round_trip():
    reply = decode_reply(encode_reply(5, np.array([1.0, -2.5, 30.0], np.float32), version=1))
    assert (reply.pos, reply.sigma, reply.version) == ((1.0, -2.5, 30.0), None, 1)
    err = decode_reply(encode_error(None, "k: expected 32"))
    assert (err.ok, err.seq, err.error, err.version) == (False, None, "k: expected 32", 1)
    with pytest.raises(WireError, match="reply"):
        decode_reply(msgpack.packb({"v": 1, "seq": 1, "ok": True}))
    with pytest.raises(ValueError, match="sigma: version 1 cannot carry it"):
        encode_reply(5, [1.0, 2.0, 3.0], [0.1, 0.1, 0.1], version=1)
    with pytest.raises(ValueError, match="empty: version 1 cannot carry it"):
        encode_request(5, 0.0, latent(), [1.0, 2.0, 3.0], [0.5, 0.5], empty=True, version=1)


MUTATIONS = {
    "v": [("v", 2), ("v", "1"), ("v", True)],
    "seq": [("seq", -1), ("seq", 2**64 - 1), ("seq", "3"), ("seq", 1.0), ("seq", False)],
    "t": [("t", math.nan), ("t", math.inf), ("t", "now"), ("t", None)],
    "k": [("k", 31), ("k", 0), ("k", 2**40), ("k", "32"), ("k", 32.0)],
    "dtype": [("dtype", "f64"), ("dtype", 1), ("dtype", None)],
    "z": [("z", b"\x00" * 127), ("z", b""), ("z", "abcd" * 32), ("z", [0.0] * 8)],
    "y_img": [
        ("y_img", [1.0, 2.0]),
        ("y_img", [1.0, math.nan, 2.0]),
        ("y_img", "xyz"),
        ("y_img", [[1], 2, 3]),
    ],
    "box": [("box", [0.5]), ("box", [math.inf, 0.5]), ("box", None)],
    "request keys": [("extra", 1), ("z", None)],
}


@pytest.mark.parametrize("field,key,value", [(f, k, v) for f, cases in MUTATIONS.items() for k, v in cases])
def test_each_bad_field_is_named(field, key, value):
    obj = fields()
    if value is None and key == "z":
        del obj["z"]
    else:
        obj[key] = value
    with pytest.raises(WireError, match=f"^{field}"):
        decode_request(msgpack.packb(obj), K)


def test_non_finite_payloads_and_scales_are_refused():
    obj = fields("f32")
    obj["z"] = np.r_[np.zeros(31), np.nan].astype("<f4").tobytes()
    with pytest.raises(WireError, match="z: value 31 is not finite"):
        decode_request(msgpack.packb(obj), K)
    obj = fields("f16")
    obj["z"] = np.r_[np.inf, np.zeros(31)].astype("<f2").tobytes()
    with pytest.raises(WireError, match="z: value 0"):
        decode_request(msgpack.packb(obj), K)
    for scale, match in ((math.nan, "scale"), (0.0, "scale: expected > 0"), (3e38, "z: value")):
        obj = fields("i8")
        obj["scale"] = scale
        with pytest.raises(WireError, match=match):
            decode_request(msgpack.packb(obj), K)
    obj = fields("i8")
    del obj["scale"]
    with pytest.raises(WireError, match="scale: required"):
        decode_request(msgpack.packb(obj), K)
    obj = fields("f16")
    obj["scale"] = 1.0
    with pytest.raises(WireError, match="scale: only for dtype i8"):
        decode_request(msgpack.packb(obj), K)


def test_error_keeps_the_seq_when_readable():
    obj = fields(seq=41)
    obj["k"] = 64
    with pytest.raises(WireError) as info:
        decode_request(msgpack.packb(obj), K)
    assert info.value.seq == 41 and "expected 32" in str(info.value)
    with pytest.raises(WireError) as info:
        decode_request(b"\x93\x01\x02", K)
    assert info.value.seq is None


def _valid(obj: dict) -> bool:
    try:
        decode_request(msgpack.packb(obj), K)
    except WireError:
        return False
    return True


def fuzz_messages(n: int, seed: int = 0) -> list[list[bytes]]:
    """``n`` malformed messages (multipart frame lists) of many kinds, none of them a valid request."""
    rng = np.random.default_rng(seed)
    valid = [
        encode_request(i, 1.0 + i, latent(i), [1.0, 2.0, 3.0], [0.5, 0.5], d, version=1)
        for i, d in enumerate(DTYPES)
    ]
    valid_v2 = [  # versions 2 and 3 (the same layout)
        encode_request(
            i, 0.0, latent(i), [1.0, 2.0, 3.0], [0.5, 0.5], d, empty=bool(i % 2), version=2 + i % 2
        )
        for i, d in enumerate(DTYPES)
    ]
    junk_values = [None, True, -1, 2**63, 1.5, math.nan, -math.inf, "x" * 20, b"\xff" * 9, [1, 2], {"a": 1}]
    out: list[list[bytes]] = []
    while len(out) < n:
        kind = int(rng.integers(9))
        base = (valid if kind < 7 else valid_v2)[int(rng.integers(len(valid)))]
        if kind == 0:  # truncated msgpack
            out.append([base[: int(rng.integers(0, len(base)))]])
        elif kind == 1:  # random bytes
            out.append([rng.bytes(int(rng.integers(0, 300)))])
        elif kind == 2:  # one field replaced by junk, or deleted
            obj = msgpack.unpackb(base)
            key = list(obj)[int(rng.integers(len(obj)))]
            if rng.random() < 0.2:
                del obj[key]
            else:
                obj[key] = junk_values[int(rng.integers(len(junk_values)))]
                if _valid(obj):  # junk that happens to fit (t = -1, scale = 1.5): break another field
                    obj["k"] = 10**12
            out.append([msgpack.packb(obj)])
        elif kind == 3:  # huge k / wrong-size z
            obj = msgpack.unpackb(base)
            obj["k"] = int(rng.choice([0, 1, 33, 2**31, 2**62]))
            out.append([msgpack.packb(obj)])
        elif kind == 4:  # bit flips in the payload that make f32/f16 values non-finite
            obj = msgpack.unpackb(valid[0])
            z = bytearray(obj["z"])
            z[4 * int(rng.integers(K)) + 3] = 0x7F | 0x80 * int(rng.integers(2))
            z[4 * int(rng.integers(K)) + 2] |= 0x80
            obj["z"] = bytes(z)
            obj["k"] = K + 1 if np.isfinite(np.frombuffer(obj["z"], "<f4")).all() else K
            out.append([msgpack.packb(obj)])
        elif kind == 5:  # not a map, ext types, deep nesting
            choice = int(rng.integers(4))
            body = [
                msgpack.packb([1, 2, 3]),
                msgpack.packb(msgpack.ExtType(5, b"abc")),
                b"\x91" * 2000 + b"\xc0",
                msgpack.packb(msgpack.Timestamp(1, 2)),
            ][choice]
            out.append([body])
        elif kind == 6:  # multipart garbage
            out.append([base] + [rng.bytes(int(rng.integers(0, 20))) for _ in range(int(rng.integers(1, 4)))])
        elif kind == 7:  # v2 / v3: one element replaced by junk, dropped, or one more
            arr = msgpack.unpackb(base)
            j = int(rng.integers(len(arr) + 1))
            if j == len(arr):
                arr.append(junk_values[int(rng.integers(len(junk_values)))])
            elif rng.random() < 0.2:
                del arr[j]
            else:
                arr[j] = junk_values[int(rng.integers(len(junk_values)))]
                if _valid_v2(arr):  # junk that happens to fit (seq = 1.5 does not; flags = True does not)
                    arr[2] = 0xE0
            out.append([msgpack.packb(arr)])
        else:  # v2 / v3: the blob cut, extended or given a NaN
            arr = msgpack.unpackb(base)
            blob = bytearray(arr[3])
            choice = int(rng.integers(3))
            if choice == 0:
                blob = blob[: int(rng.integers(len(blob)))]
            elif choice == 1:
                blob += rng.bytes(int(rng.integers(1, 40)))
            else:  # a quiet NaN in the last float (box v), which every dtype's blob ends with
                blob[-4:] = np.array([np.nan], "<f4").tobytes()
            arr[3] = bytes(blob)
            out.append([msgpack.packb(arr)])
    return out


def _valid_v2(arr: list) -> bool:
    try:
        decode_request(msgpack.packb(arr), K)
    except WireError:
        return False
    return True


def test_fuzz_then_a_valid_request_is_still_answered():
    import zmq

    messages = fuzz_messages(10_000)
    for frames in messages:  # none of them is valid
        if len(frames) == 1:
            with pytest.raises(WireError):
                decode_request(frames[0], K)
    z, y_img, box = latent(3), np.array([1.5, -2.0, 30.0], np.float32), np.array([0.4, 0.6], np.float32)
    expected, _, _ = fake_engine(z[None], y_img[None], box[None], np.zeros(1, bool))
    with fake_server() as address:
        ctx = zmq.Context.instance()
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(address)
        replies = []
        try:
            for start in range(0, len(messages), 500):  # in chunks: the server's reply queue stays short
                chunk = messages[start : start + 500]
                for frames in chunk:
                    sock.send_multipart(frames)
                while len(replies) < start + len(chunk) and sock.poll(5000):
                    replies.append(decode_reply(sock.recv_multipart()[-1]))
        finally:
            sock.close(linger=0)
        assert len(replies) == len(messages)  # every one answered (none could be dropped here)
        assert not any(r.ok for r in replies)
        assert all(r.error for r in replies)
        # each error reply in the version the message claimed by its first bytes (map: 1, array: 2 or 3)
        assert [r.version for r in replies] == [wire_version(frames[0]) for frames in messages]
        assert 1000 < sum(r.version == 2 for r in replies) < 8000
        assert 300 < sum(r.version == 3 for r in replies) < 3000
        # Oversize frames: ZeroMQ drops them (and the sender's connection); the server lives on.
        assert request_reply(address, b"\x00" * (2 * MAX_MESSAGE_BYTES), timeout_s=1.0) is None
        good = request_reply(address, encode_request(99, 0.0, z, y_img, box, version=1))
    reply = decode_reply(good)
    assert reply.ok and reply.seq == 99
    assert np.asarray(reply.pos, np.float32).tobytes() == expected[0].tobytes()
