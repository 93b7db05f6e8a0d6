"""The edge -> server wire format: version 1 (one msgpack map per message), versions 2 and 3 (one compact array).

docs/wire-format.md is the specification (an independent client is written from it alone); this module is
prinet's implementation of it. A request carries one frame's latent ``z`` (k values, sent as ``f32``, ``f16``
or ``i8`` with one symmetric scale per vector), the image base estimate ``y_img`` and the detector box centre
``box`` (the server needs it to map the ray-space output back to the LiDAR frame, :mod:`prinet.train.targets`);
version 2 adds the ``empty`` flag (the depth view had no LiDAR point) and returns a per-axis ``sigma`` with the
position; version 3 sends version 2's request and returns the frame's class too (its id, -1 for a run without a
class head, and the class probabilities). A map is version 1, an array version 2 or later, and each reply is in
its request's version.
Decoding checks every field's presence, type, size and value before anything is used, and raises
:class:`WireError` (a ``ValueError``) with one line naming the field; the server turns that into an error
reply. Nothing but msgpack's own types crosses the wire (no pickle, no ext types).

Shapes: z (k,) float32; y_img (3,); box (2,); pos (3,); sigma (3,); probs (C,)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

#: Versions this module reads and writes; the last is the default for new requests.
VERSIONS = (1, 2, 3)
WIRE_VERSION = VERSIONS[-1]
#: Payload dtypes: name -> little-endian numpy dtype of one latent value.
DTYPES = {"f32": np.dtype("<f4"), "f16": np.dtype("<f2"), "i8": np.dtype("i1")}
#: The largest message (bytes) a server accepts; larger ones are dropped by ZeroMQ (``MAXMSGSIZE``).
MAX_MESSAGE_BYTES = 65536
MAX_SEQ = 2**63 - 1
REQUIRED = ("v", "seq", "t", "k", "dtype", "z", "y_img", "box")
OPTIONAL = ("scale",)  # present exactly when dtype is i8
#: Versions 2 and 3: the wire seq is the client's counter modulo this (16 bits: at most 3 bytes of msgpack).
SEQ_MODULUS = 1 << 16
#: Versions 2 and 3 ``flags``: bits 0-3 the dtype code, bit 4 ``empty``; bits 5-7 are reserved and must be 0.
DTYPE_CODES = {"f32": 0, "f16": 1, "i8": 2}
FLAG_DTYPE, FLAG_EMPTY = 0x0F, 0x10
_CODE_DTYPES = {code: name for name, code in DTYPE_CODES.items()}
_F4 = np.dtype("<f4")
#: Version 3: how far from 1 the sum of a reply's class probabilities may be (float32 softmax: ~1e-7 x C).
PROBS_SUM_TOL = 1e-3
#: Bounds msgpack applies while unpacking, so a hostile message cannot make the server allocate much.
_UNPACK_LIMITS = {
    "max_str_len": 1024,
    "max_bin_len": MAX_MESSAGE_BYTES,
    "max_array_len": 16,
    "max_map_len": 16,
    "max_ext_len": 0,
}


class WireError(ValueError):
    """A message that breaks the format; ``seq`` is the request's sequence number when it was readable and
    ``version`` the version its error reply is written in (the request's, or 1 when that is unknown)."""

    def __init__(self, message: str, seq: int | None = None, version: int = 1) -> None:
        super().__init__(message)
        self.seq = seq
        self.version = version


@dataclass(frozen=True)
class Request:
    """A decoded, validated request: ``z`` already dequantised to float32. Shapes: z (k,).

    ``seq`` is the wire seq (versions 2 and 3: the client's counter mod 2^16); ``t`` is None in versions 2 and
    3 (not sent); ``empty`` is False in version 1 (it cannot say).
    """

    seq: int
    t: float | None
    dtype: str
    z: np.ndarray
    y_img: tuple[float, float, float]
    box: tuple[float, float]
    empty: bool = False
    version: int = 1


@dataclass(frozen=True)
class Reply:
    """A decoded reply: ``pos`` (metres, LiDAR frame) when ``ok``, else ``error``; ``sigma`` (metres, per
    axis) from version 2 on, None in version 1; in version 3 ``class_id`` (the run's class id of the most
    probable class, -1 for a run without a class head) and ``probs`` (C,) (every class's probability in the
    run's class order; ``()`` without a class head), None before. ``seq`` as it came on the wire."""

    seq: int | None
    ok: bool
    pos: tuple[float, float, float] | None = None
    error: str | None = None
    sigma: tuple[float, float, float] | None = None
    version: int = 1
    class_id: int | None = None
    probs: tuple[float, ...] | None = None

    @property
    def class_prob(self) -> float | None:
        """The probability of ``class_id`` (the largest of ``probs``); None without a class."""
        return max(self.probs) if self.probs else None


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


def wire_version(data: bytes) -> int:
    """The version a message claims by its first bytes: 1 unless it is a msgpack array; an array is 3 when it is
    a fixarray whose first element is the fixint 3, else 2.

    Used to answer even an unreadable message in a version its sender reads."""
    first = data[0] if len(data) else 0
    if not (0x90 <= first <= 0x9F or first in (0xDC, 0xDD)):
        return 1
    return 3 if 0x91 <= first <= 0x9F and len(data) > 1 and data[1] == 3 else 2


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


def _check_version(version: int) -> None:
    if version not in VERSIONS:
        raise ValueError(f"version: expected one of {list(VERSIONS)}, found {version!r}")


def encode_request(
    seq: int,
    t: float,
    z: np.ndarray,
    y_img: np.ndarray,
    box: np.ndarray,
    dtype: str = "f32",
    empty: bool = False,
    version: int = WIRE_VERSION,
) -> bytes:
    """One request message. Shapes: z (k,); y_img (3,); box (2,) = bbox[4:6] of eq. (6).

    Versions 2 and 3 (the same layout) send ``seq mod 2^16`` and no ``t`` (the server is stateless, so a time
    never has to travel); version 1 sends both and cannot carry ``empty``.
    """
    _check_version(version)
    payload, scale = quantize(z, dtype)
    y_img, box = _floats(y_img, 3, "y_img"), _floats(box, 2, "box")
    if not 0 <= int(seq) <= MAX_SEQ:
        raise ValueError(f"seq: expected an integer in [0, 2^63), found {seq}")
    if version >= 2:
        flags = DTYPE_CODES[dtype] | (FLAG_EMPTY if empty else 0)
        tail = ([scale] if scale is not None else []) + y_img + box
        blob = payload + np.asarray(tail, _F4).tobytes()
        return msgpack.packb([version, int(seq) % SEQ_MODULUS, flags, blob])
    if empty:
        raise ValueError("empty: version 1 cannot carry it; send version 2 or 3")
    fields = {"v": 1, "seq": int(seq), "t": float(t), "k": int(np.asarray(z).shape[0])}
    fields["dtype"] = dtype
    if scale is not None:
        fields["scale"] = scale
    return _pack(fields | {"z": payload, "y_img": y_img, "box": box})


def encode_reply(
    seq: int,
    pos: np.ndarray,
    sigma: np.ndarray | None = None,
    version: int = WIRE_VERSION,
    class_id: int = -1,
    probs: np.ndarray | None = None,
) -> bytes:
    """A success reply: ``pos`` (3,) metres in the LiDAR frame; from version 2 on also ``sigma`` (3,) metres;
    in version 3 also ``class_id`` (the run's id of the most probable class, -1 without a class head) and
    ``probs`` (C,) in the run's class order (``None``: no class head)."""
    _check_version(version)
    pos = _floats(pos, 3, "pos")
    if version < 3 and (probs is not None or class_id != -1):
        raise ValueError(f"class: version {version} cannot carry it; send version 3")
    if version == 1:
        if sigma is not None:
            raise ValueError("sigma: version 1 cannot carry it; send version 2 or 3")
        return _pack({"v": 1, "seq": int(seq), "ok": True, "pos": pos})
    if sigma is None:
        raise ValueError(f"sigma: required in version {version}")
    values = pos + _floats(sigma, 3, "sigma")
    if version == 2:
        return msgpack.packb([2, int(seq) % SEQ_MODULUS, np.asarray(values, _F4).tobytes()])
    probs = [] if probs is None else [float(v) for v in np.asarray(probs, np.float32).reshape(-1)]
    if (class_id == -1) != (not probs) or class_id < -1:
        raise ValueError(
            f"class_id: expected -1 exactly when there are no probs, found {class_id} with {len(probs)}"
        )
    body = np.asarray(values + probs, _F4).tobytes()
    return msgpack.packb([3, int(seq) % SEQ_MODULUS, body, int(class_id)])


def encode_error(seq: int | None, message: str, version: int = 1) -> bytes:
    """An error reply (``seq`` None when the request's sequence number was unreadable)."""
    _check_version(version)
    if version >= 2:
        return msgpack.packb([version, None if seq is None else int(seq) % SEQ_MODULUS, str(message)[:512]])
    return _pack({"v": 1, "seq": seq, "ok": False, "error": str(message)[:512]})


def _floats(values, n: int, name: str) -> list[float]:
    out = [float(v) for v in np.asarray(values, np.float64).reshape(-1)]
    if len(out) != n:
        raise ValueError(f"{name}: expected {n} values, found {len(out)}")
    return out


def _unpack(data: bytes) -> dict | list:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"message: expected bytes, found {type(data).__name__}")
    version = wire_version(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(
            f"message: {len(data)} bytes, more than the {MAX_MESSAGE_BYTES} allowed", None, version
        )
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, timestamp=0, **_UNPACK_LIMITS)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:  # ExtraData, FormatError, StackError...
        text = f"message: not one msgpack value ({type(exc).__name__}: {exc})"[:200]
        raise WireError(text, None, version) from None
    if not isinstance(obj, dict | list):
        raise WireError(f"message: expected a msgpack map (v1) or array (v2, v3), found {type(obj).__name__}")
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
    """A v1 message's ``seq`` when valid (else None), after checking ``v``."""
    seq = obj.get("seq")
    seq = seq if _is_int(seq) and 0 <= seq <= MAX_SEQ else None
    v = obj.get("v")
    if not _is_int(v) or v != 1:
        raise WireError(f"v: expected wire version 1 in a map (2 is an array), found {_show(v)}", seq)
    return seq


def _check_header_array(arr: list) -> tuple[int, int | None]:
    """An array message's version and its ``seq`` when valid (else None), after checking the version (an
    unknown one is answered in version 2, the array form every array client reads)."""
    seq = arr[1] if len(arr) > 1 and _is_int(arr[1]) and 0 <= arr[1] < SEQ_MODULUS else None
    v = arr[0] if arr else None
    if not _is_int(v) or v < 2:
        raise WireError(
            f"v: expected wire version 2 or 3 as an array's first element, found {_show(v)}", seq, 2
        )
    if v not in VERSIONS:
        raise WireError(f"v: wire version {v} is not spoken here (1: map, 2 and 3: array)", seq, 2)
    return v, seq


def _check_length(arr: list, n: int, what: str, v: int, seq: int | None) -> None:
    if len(arr) != n:
        raise WireError(f"message: expected an array of {n} ({what}), found {len(arr)} elements", seq, v)


def decode_request(data: bytes, k: int) -> Request:
    """Validate and decode one request (any version) for a model of latent size ``k``; raises
    :class:`WireError` (its ``version`` is the one to answer in)."""
    obj = _unpack(data)
    if isinstance(obj, list):
        return _decode_request_array(obj, k)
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
    z = _finite_latent(payload, dtype, scale, seq, 1)
    y_img = _numbers(obj, "y_img", 3, seq)
    box = _numbers(obj, "box", 2, seq)
    return Request(seq, t, dtype, z, y_img, box)  # type: ignore[arg-type]


def _finite_latent(
    payload: bytes, dtype: str, scale: float | None, seq: int | None, version: int
) -> np.ndarray:
    z = dequantize(payload, dtype, scale)
    bad = np.flatnonzero(~np.isfinite(z))
    if bad.size:
        raise WireError(f"z: value {bad[0]} is not finite ({z[bad[0]]})", seq, version)
    return z


def _decode_request_array(arr: list, k: int) -> Request:
    """``[v, seq, flags, blob]`` (v 2 or 3), blob = z ‖ scale (i8 only) ‖ y_img ‖ box, floats little-endian f32."""
    v, seq = _check_header_array(arr)
    _check_length(arr, 4, "v, seq, flags, blob", v, seq)
    if seq is None:
        raise WireError(f"seq: expected an integer in [0, {SEQ_MODULUS - 1}], found {_show(arr[1])}", None, v)
    flags, blob = arr[2], arr[3]
    if not _is_int(flags) or not 0 <= flags <= 0xFF:
        raise WireError(f"flags: expected an integer in [0, 255], found {_show(flags)}", seq, v)
    if flags & ~(FLAG_DTYPE | FLAG_EMPTY):
        raise WireError(
            f"flags: reserved bits set in 0x{flags:02x} (defined: 0x0f dtype, 0x10 empty)", seq, v
        )
    dtype = _CODE_DTYPES.get(flags & FLAG_DTYPE)
    if dtype is None:
        raise WireError(f"flags: dtype code {flags & FLAG_DTYPE} unknown (0 f32, 1 f16, 2 i8)", seq, v)
    if not isinstance(blob, bytes):
        raise WireError(f"blob: expected bin, found {_show(blob)}", seq, v)
    n_z = k * DTYPES[dtype].itemsize
    n_scale = 4 if dtype == "i8" else 0
    if len(blob) != n_z + n_scale + 20:
        layout = f"z {k} x {dtype}{' + scale 4' if n_scale else ''} + y_img 12 + box 8"
        raise WireError(f"blob: expected {n_z + n_scale + 20} bytes ({layout}), found {len(blob)}", seq, v)
    tail = np.frombuffer(blob, _F4, offset=n_z)  # (scale,) + y_img (3,) + box (2,)
    scale = None
    if n_scale:
        scale = float(tail[0])
        if not (math.isfinite(scale) and scale > 0):
            raise WireError(f"scale: expected a finite number > 0, found {scale!r}", seq, v)
    z = _finite_latent(blob[:n_z], dtype, scale, seq, v)
    y_img, box = tail[-5:-2], tail[-2:]
    for name, values in (("y_img", y_img), ("box", box)):
        if not np.isfinite(values).all():
            raise WireError(f"{name}: expected {len(values)} finite numbers, found {values.tolist()}", seq, v)
    return Request(
        seq, None, dtype, z, tuple(map(float, y_img)), tuple(map(float, box)), bool(flags & FLAG_EMPTY), v
    )  # type: ignore[arg-type]


def decode_reply(data: bytes) -> Reply:
    """Validate and decode one reply (any version; the client side); raises :class:`WireError`."""
    obj = _unpack(data)
    if isinstance(obj, list):
        return _decode_reply_array(obj)
    seq = _check_header(obj)
    ok = obj.get("ok")
    if ok is True:
        if seq is None or set(obj) != {"v", "seq", "ok", "pos"}:
            raise WireError(f"reply: expected keys v, seq, ok, pos with an integer seq, found {sorted(obj)}")
        return Reply(seq, True, pos=_numbers(obj, "pos", 3, seq))  # type: ignore[arg-type]
    if ok is False and isinstance(obj.get("error"), str) and set(obj) == {"v", "seq", "ok", "error"}:
        return Reply(seq, False, error=obj["error"])
    raise WireError(f"reply: neither a position nor an error reply (keys {sorted(map(str, obj))})", seq)


def _decode_reply_array(arr: list) -> Reply:
    """v2: ``[2, seq, bin(pos f32 x 3 ‖ sigma f32 x 3)]``; v3: ``[3, seq, bin(pos ‖ sigma ‖ probs f32 x C),
    class_id]``; errors ``[v, seq | nil, str]``."""
    v, seq = _check_header_array(arr)
    body = arr[2] if len(arr) > 2 else None
    if isinstance(body, str) and len(arr) == 3 and (seq is not None or arr[1] is None):
        return Reply(seq, False, error=body, version=v)
    what = "v, seq, body" if v == 2 else "v, seq, body, class_id"
    _check_length(arr, len(what.split(", ")), what, v, seq)
    n_probs = (len(body) - 24) // 4 if isinstance(body, bytes) and len(body) >= 24 else -1
    if n_probs < 0 or len(body) != 24 + 4 * n_probs or (v == 2 and n_probs) or seq is None:
        want = "bin 24 | str" if v == 2 else "bin 24 + 4 x C, class_id | str"
        raise WireError(
            f"reply: expected [{v}, seq, {want}], found [{v}, {_show(arr[1])}, {_show(body)}]", seq, v
        )
    values = np.frombuffer(body, _F4)  # pos (3,) + sigma (3,) + probs (C,)
    if not np.isfinite(values).all() or (values[3:6] < 0).any():
        raise WireError(
            f"reply: expected a finite pos and a finite sigma >= 0, found {values[:6].tolist()}", seq, v
        )
    pos, sigma = tuple(map(float, values[:3])), tuple(map(float, values[3:6]))
    if v == 2:
        return Reply(seq, True, pos=pos, sigma=sigma, version=2)  # type: ignore[arg-type]
    probs, class_id = values[6:], arr[3]
    if not _is_int(class_id) or class_id < -1 or (class_id == -1) != (n_probs == 0):
        raise WireError(
            f"class_id: expected -1 exactly when the reply has no probs, found {_show(class_id)} with {n_probs}",
            seq,
            3,
        )
    if n_probs and ((probs < 0).any() or (probs > 1).any() or abs(float(probs.sum()) - 1) > PROBS_SUM_TOL):
        raise WireError(
            f"probs: expected probabilities in [0, 1] summing to 1, found {probs.tolist()}", seq, 3
        )
    probs = tuple(map(float, probs))
    return Reply(seq, True, pos, None, sigma, 3, class_id, probs)  # type: ignore[arg-type]


__all__ = [
    "DTYPES",
    "DTYPE_CODES",
    "FLAG_EMPTY",
    "MAX_MESSAGE_BYTES",
    "PROBS_SUM_TOL",
    "SEQ_MODULUS",
    "VERSIONS",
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
    "wire_version",
]
