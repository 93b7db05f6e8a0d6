"""The edge -> server wire format, version 1: one msgpack map per request and per reply.

docs/wire-format.md is the specification (an independent client is written from it alone); this module is
prinet's implementation of it. A request carries one frame's latent ``z`` (k values, sent as ``f32``, ``f16``
or ``i8`` with one symmetric scale per vector), the image base estimate ``y_img`` and the detector box centre
``box`` (the server needs it to map the ray-space output back to the LiDAR frame, :mod:`prinet.train.targets`).
Decoding checks every field's presence, type, size and value before anything is used, and raises
:class:`WireError` (a ``ValueError``) with one line naming the field; the server turns that into an error
reply. Nothing but msgpack's own types crosses the wire (no pickle, no ext types).

Shapes: z (k,) float32; y_img (3,); box (2,); pos (3,)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

WIRE_VERSION = 1
#: Payload dtypes: name -> little-endian numpy dtype of one latent value.
DTYPES = {"f32": np.dtype("<f4"), "f16": np.dtype("<f2"), "i8": np.dtype("i1")}
#: The largest message (bytes) a server accepts; larger ones are dropped by ZeroMQ (``MAXMSGSIZE``).
MAX_MESSAGE_BYTES = 65536
MAX_SEQ = 2**63 - 1
REQUIRED = ("v", "seq", "t", "k", "dtype", "z", "y_img", "box")
OPTIONAL = ("scale",)  # present exactly when dtype is i8
#: Bounds msgpack applies while unpacking, so a hostile message cannot make the server allocate much.
_UNPACK_LIMITS = {
    "max_str_len": 1024,
    "max_bin_len": MAX_MESSAGE_BYTES,
    "max_array_len": 16,
    "max_map_len": 16,
    "max_ext_len": 0,
}


class WireError(ValueError):
    """A message that breaks the format; ``seq`` is the request's sequence number when it was readable."""

    def __init__(self, message: str, seq: int | None = None) -> None:
        super().__init__(message)
        self.seq = seq


@dataclass(frozen=True)
class Request:
    """A decoded, validated request: ``z`` already dequantised to float32. Shapes: z (k,)."""

    seq: int
    t: float
    dtype: str
    z: np.ndarray
    y_img: tuple[float, float, float]
    box: tuple[float, float]


@dataclass(frozen=True)
class Reply:
    """A decoded reply: ``pos`` (metres, LiDAR frame) when ``ok``, else ``error``."""

    seq: int | None
    ok: bool
    pos: tuple[float, float, float] | None = None
    error: str | None = None


def quantize(z: np.ndarray, dtype: str) -> tuple[bytes, float | None]:
    """The payload bytes of latent ``z`` (k,) in ``dtype``, and the i8 scale (``None`` otherwise).

    i8 is symmetric per vector: ``scale = max|z| / 127`` (float32; 1 for an all-zero vector),
    ``q = round(z / scale)`` in [-127, 127], and the receiver takes ``q * scale``.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {list(DTYPES)}, found {dtype!r}")
    z = np.asarray(z, np.float32)
    if z.ndim != 1 or not np.isfinite(z).all():
        raise ValueError(f"quantize: expected a finite (k,) latent, found shape {z.shape}")
    if dtype != "i8":
        with np.errstate(over="ignore"):
            q = z.astype(DTYPES[dtype])
        if not np.isfinite(q).all():
            raise ValueError(f"quantize: latent exceeds the {dtype} range (max |z| {np.abs(z).max():g})")
        return q.tobytes(), None
    scale = np.float32(np.abs(z).max() / np.float32(127.0))
    if scale == 0 or not np.isfinite(scale):
        scale = np.float32(1.0)
    q = np.clip(np.rint(z / scale), -127, 127).astype(np.int8)
    return q.tobytes(), float(scale)


def dequantize(payload: bytes, dtype: str, scale: float | None) -> np.ndarray:
    """The float32 latent (k,) of a payload (the inverse of :func:`quantize`, exact for f32)."""
    values = np.frombuffer(payload, DTYPES[dtype]).astype(np.float32)
    if dtype != "i8":
        return values
    with np.errstate(over="ignore"):  # a huge scale gives inf, which the caller refuses
        return values * np.float32(scale)


# Floats that are float32 values on the edge (y_img, box, scale, pos) travel as msgpack float 32, which
# holds them exactly; the timestamp needs float 64.
_PACK_64 = msgpack.Packer(use_single_float=False)
_PACK_32 = msgpack.Packer(use_single_float=True)
_SINGLE = frozenset(("scale", "y_img", "box", "pos"))


def _pack(fields: dict) -> bytes:
    parts = [_PACK_64.pack_map_header(len(fields))]
    for key, value in fields.items():
        parts += [_PACK_64.pack(key), (_PACK_32 if key in _SINGLE else _PACK_64).pack(value)]
    return b"".join(parts)


def encode_request(
    seq: int, t: float, z: np.ndarray, y_img: np.ndarray, box: np.ndarray, dtype: str = "f32"
) -> bytes:
    """One request message. Shapes: z (k,); y_img (3,); box (2,) = bbox[4:6] of eq. (6)."""
    payload, scale = quantize(z, dtype)
    fields = {"v": WIRE_VERSION, "seq": int(seq), "t": float(t), "k": int(np.asarray(z).shape[0])}
    fields["dtype"] = dtype
    if scale is not None:
        fields["scale"] = scale
    fields |= {"z": payload, "y_img": _floats(y_img, 3, "y_img"), "box": _floats(box, 2, "box")}
    return _pack(fields)


def encode_reply(seq: int, pos: np.ndarray) -> bytes:
    """A success reply: ``pos`` (3,) metres in the LiDAR frame."""
    return _pack({"v": WIRE_VERSION, "seq": int(seq), "ok": True, "pos": _floats(pos, 3, "pos")})


def encode_error(seq: int | None, message: str) -> bytes:
    """An error reply (``seq`` None when the request's sequence number was unreadable)."""
    return _pack({"v": WIRE_VERSION, "seq": seq, "ok": False, "error": str(message)[:512]})


def _floats(values, n: int, name: str) -> list[float]:
    out = [float(v) for v in np.asarray(values, np.float64).reshape(-1)]
    if len(out) != n:
        raise ValueError(f"{name}: expected {n} values, found {len(out)}")
    return out


def _unpack(data: bytes) -> dict:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"message: expected bytes, found {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(f"message: {len(data)} bytes, more than the {MAX_MESSAGE_BYTES} allowed")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, timestamp=0, **_UNPACK_LIMITS)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:  # ExtraData, FormatError, StackError...
        raise WireError(f"message: not one msgpack value ({type(exc).__name__}: {exc})"[:200]) from None
    if not isinstance(obj, dict):
        raise WireError(f"message: expected a msgpack map, found {type(obj).__name__}")
    return obj


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _number(obj: dict, key: str, seq: int | None) -> float:
    x = obj[key]
    if not (_is_int(x) or isinstance(x, float)) or not math.isfinite(x):
        raise WireError(f"{key}: expected a finite number, found {_show(x)}", seq)
    return float(x)


def _numbers(obj: dict, key: str, n: int, seq: int | None) -> tuple[float, ...]:
    x = obj[key]
    if not isinstance(x, list) or len(x) != n:
        raise WireError(f"{key}: expected an array of {n} numbers, found {_show(x)}", seq)
    if not all((_is_int(v) or isinstance(v, float)) and math.isfinite(v) for v in x):
        raise WireError(f"{key}: expected {n} finite numbers, found {_show(x)}", seq)
    return tuple(float(v) for v in x)


def _show(x: object) -> str:
    text = repr(x)
    return f"{type(x).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"


def _check_header(obj: dict) -> int | None:
    """The message's ``seq`` when valid (else None), after checking ``v``."""
    seq = obj.get("seq")
    seq = seq if _is_int(seq) and 0 <= seq <= MAX_SEQ else None
    v = obj.get("v")
    if not _is_int(v) or v != WIRE_VERSION:
        raise WireError(f"v: expected wire version {WIRE_VERSION}, found {_show(v)}", seq)
    return seq


def decode_request(data: bytes, k: int) -> Request:
    """Validate and decode one request for a model of latent size ``k``; raises :class:`WireError`."""
    obj = _unpack(data)
    seq = _check_header(obj)
    missing = [key for key in REQUIRED if key not in obj]
    unknown = sorted(str(key) for key in obj if key not in REQUIRED + OPTIONAL)
    if missing or unknown:
        what = f"missing {missing}" if missing else f"unknown {unknown[:4]}"
        raise WireError(f"request keys: {what} (expected {list(REQUIRED)} + scale for i8)", seq)
    if seq is None:
        raise WireError(f"seq: expected an integer in [0, 2^63), found {_show(obj['seq'])}")
    t = _number(obj, "t", seq)
    if not _is_int(obj["k"]) or obj["k"] != k:
        raise WireError(f"k: expected {k} (this model's latent size), found {_show(obj['k'])}", seq)
    dtype = obj["dtype"]
    if not isinstance(dtype, str) or dtype not in DTYPES:
        raise WireError(f"dtype: expected one of {list(DTYPES)}, found {_show(dtype)}", seq)
    scale = None
    if dtype == "i8":
        if "scale" not in obj:
            raise WireError("scale: required for dtype i8", seq)
        scale = _number(obj, "scale", seq)
        if scale <= 0:
            raise WireError(f"scale: expected > 0, found {scale!r}", seq)
    elif "scale" in obj:
        raise WireError(f"scale: only for dtype i8, found it with {dtype}", seq)
    payload = obj["z"]
    if not isinstance(payload, bytes):
        raise WireError(f"z: expected bin, found {_show(payload)}", seq)
    want = k * DTYPES[dtype].itemsize
    if len(payload) != want:
        raise WireError(f"z: expected {want} bytes (k={k} x {dtype}), found {len(payload)}", seq)
    z = dequantize(payload, dtype, scale)
    bad = np.flatnonzero(~np.isfinite(z))
    if bad.size:
        raise WireError(f"z: value {bad[0]} is not finite ({z[bad[0]]})", seq)
    y_img = _numbers(obj, "y_img", 3, seq)
    box = _numbers(obj, "box", 2, seq)
    return Request(seq, t, dtype, z, y_img, box)  # type: ignore[arg-type]


def decode_reply(data: bytes) -> Reply:
    """Validate and decode one reply (the client side); raises :class:`WireError`."""
    obj = _unpack(data)
    seq = _check_header(obj)
    ok = obj.get("ok")
    if ok is True:
        if seq is None or set(obj) != {"v", "seq", "ok", "pos"}:
            raise WireError(f"reply: expected keys v, seq, ok, pos with an integer seq, found {sorted(obj)}")
        return Reply(seq, True, pos=_numbers(obj, "pos", 3, seq))  # type: ignore[arg-type]
    if ok is False and isinstance(obj.get("error"), str) and set(obj) == {"v", "seq", "ok", "error"}:
        return Reply(seq, False, error=obj["error"])
    raise WireError(f"reply: neither a position nor an error reply (keys {sorted(map(str, obj))})", seq)


__all__ = [
    "DTYPES",
    "MAX_MESSAGE_BYTES",
    "WIRE_VERSION",
    "Reply",
    "Request",
    "WireError",
    "decode_reply",
    "decode_request",
    "dequantize",
    "encode_error",
    "encode_reply",
    "encode_request",
    "quantize",
]
