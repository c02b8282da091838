"""The RVAF wire codec: one binary frame per bridge message, numpy arrays without pickle.

Frame layout (version 1, docs/ARCHITECTURE.md, "Wire format"):

    magic          b"RVAF"                          4 bytes
    version        uint16, little endian            2 bytes
    header length  uint32, little endian            4 bytes
    header         UTF-8 JSON object
                   {"kind": str, "meta": {...},
                    "arrays": [{"name", "dtype", "shape", "offset", "nbytes"}, ...]}
    payload        each array's raw little-endian C-order bytes at its offset

Offsets count from the start of the payload. The encoder puts every array at a multiple of 8
and pads the header with trailing spaces (still valid JSON) so that the payload itself starts at a
multiple of 8 in the frame: decoded arrays are then aligned whenever the frame's buffer is. The
decoder does not demand alignment; numpy reads unaligned views correctly, only more slowly.

Only bool, uint8/16/32/64, int8/16/32/64 and float16/32/64 travel, so nothing on the wire can hold
a Python object (the same reason openpi-client sends numpy without pickle). Decoding treats the
frame as untrusted: any malformed input raises `WireError`, never anything else, and its `reason`
is a short machine-readable code that `RejectCounter` tallies so that a node keeps running.
Decoded arrays are read-only zero-copy views into the frame's buffer.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ALLOWED_DTYPES",
    "MAGIC",
    "REASONS",
    "SUPPORTED_VERSIONS",
    "WIRE_VERSION",
    "Message",
    "RejectCounter",
    "WireError",
    "decode_message",
    "encode_message",
]

logger = logging.getLogger(__name__)

MAGIC = b"RVAF"
WIRE_VERSION = 1
SUPPORTED_VERSIONS: tuple[int, ...] = (WIRE_VERSION,)

# dtype names as written in the header; the byte order is always little endian.
ALLOWED_DTYPES: tuple[str, ...] = (
    "bool",
    "uint8",
    "uint16",
    "uint32",
    "uint64",
    "int8",
    "int16",
    "int32",
    "int64",
    "float16",
    "float32",
    "float64",
)
_WIRE_DTYPES: dict[str, np.dtype[Any]] = {
    name: np.dtype(name).newbyteorder("<") for name in ALLOWED_DTYPES
}

# Machine-readable rejection codes, one per part of the frame that can be wrong.
REASONS: tuple[str, ...] = (
    "truncated",  # shorter than the fixed prefix, or than the header length it declares
    "bad_magic",  # does not start with MAGIC: not an RVAF frame at all
    "bad_version",  # a version this decoder does not read
    "bad_header",  # header not UTF-8 JSON, not an object, missing/unknown/mistyped fields
    "bad_array",  # an array entry that is malformed or does not fit the payload
)

_PREFIX = struct.Struct("<4sHI")  # magic, version, header length: 10 bytes
_ALIGN = 8  # every array (and the payload) starts at a multiple of this many bytes
_MAX_NDIM = 32  # numpy 1.x's limit; numpy 2 allows 64, but 32 is what both can build
_MAX_BYTES = int(np.iinfo(np.intp).max)  # numpy refuses shapes whose size exceeds this
_HEADER_FIELDS = frozenset({"kind", "meta", "arrays"})
_ARRAY_FIELDS = frozenset({"name", "dtype", "shape", "offset", "nbytes"})


class WireError(ValueError):
    """A frame that cannot be encoded or decoded; `reason` is one of `REASONS`."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown WireError reason {reason!r}; expected one of {REASONS}")
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, eq=False)  # eq=False: `==` on dicts of arrays would be ambiguous
class Message:
    """One decoded frame."""

    kind: str  # what the message is, e.g. "camera_frame"
    meta: dict[str, Any]  # the sender's JSON metadata
    arrays: dict[str, np.ndarray]  # read-only views into the frame's buffer, in frame order

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}: {v.dtype.name}{list(v.shape)}" for k, v in self.arrays.items())
        return f"Message(kind={self.kind!r}, meta={self.meta!r}, arrays={{{shapes}}})"


def _padding(n: int) -> int:
    return -n % _ALIGN


def _check_json(value: object, where: str) -> None:
    """Refuse what JSON would not round-trip exactly (numpy scalars, NaN, non-str keys)."""
    if value is None or isinstance(value, (bool, int, str)):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise WireError("bad_header", f"{where} is {value}; JSON holds only finite numbers")
        return
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise WireError("bad_header", f"{where} has key {key!r}; JSON keys must be str")
            _check_json(item, f"{where}[{key!r}]")
        return
    if isinstance(value, (list, tuple)):  # a tuple comes back as a list
        for i, item in enumerate(value):
            _check_json(item, f"{where}[{i}]")
        return
    raise WireError(
        "bad_header",
        f"{where} is a {type(value).__module__}.{type(value).__qualname__}; expected None, bool,"
        " int, float, str, list or dict (convert numpy scalars with .item())",
    )


def _wire_array(name: object, value: object) -> tuple[str, np.ndarray]:
    """Check one array for encoding; return its dtype name and a little-endian C-order copy."""
    if not isinstance(name, str) or not name:
        raise WireError("bad_array", f"array name {name!r} must be a non-empty str")
    if not isinstance(value, (np.ndarray, np.generic)):
        raise WireError(
            "bad_array",
            f"array {name!r} is a {type(value).__qualname__}; expected a numpy array"
            " (wrap it with np.asarray and pick its dtype)",
        )
    dtype = value.dtype
    # `fields` and `subdtype` keep structured and sub-array dtypes out even if a name matched.
    if dtype.name not in _WIRE_DTYPES or dtype.fields is not None or dtype.subdtype is not None:
        raise WireError(
            "bad_array",
            f"array {name!r} has dtype {dtype.str!r} ({dtype.name}); allowed: "
            + ", ".join(ALLOWED_DTYPES),
        )
    # Converts big-endian input to little endian and non-contiguous input to C order; no copy
    # when the array is already both. (Not np.ascontiguousarray: it turns 0-d into 1-d.)
    return dtype.name, np.asarray(value, dtype=_WIRE_DTYPES[dtype.name], order="C")


def encode_message(
    kind: str,
    arrays: Mapping[str, np.ndarray],
    meta: Mapping[str, Any] | None = None,
) -> bytes:
    """Encode one frame. Raises `WireError` for a dtype, name or meta value that cannot travel."""
    if not isinstance(kind, str) or not kind:
        raise WireError("bad_header", f"kind must be a non-empty str, got {kind!r}")
    meta = {} if meta is None else meta
    if not isinstance(meta, Mapping):
        raise WireError("bad_header", f"meta must be a mapping, got {type(meta).__qualname__}")
    try:
        _check_json(meta, "meta")
    except RecursionError as exc:  # a circular or absurdly deep meta
        raise WireError("bad_header", "meta is circular or nested too deeply") from exc

    entries: list[dict[str, Any]] = []
    payload: list[bytes | memoryview] = []
    offset = 0
    for name, value in arrays.items():
        dtype_name, array = _wire_array(name, value)
        pad = _padding(offset)
        if pad:
            payload.append(bytes(pad))
            offset += pad
        entries.append(
            {
                "name": name,
                "dtype": dtype_name,
                "shape": list(array.shape),
                "offset": offset,
                "nbytes": array.nbytes,
            }
        )
        if array.nbytes:
            # No copy until join. The ignore: numpy's stubs declare ndarray's buffer protocol
            # only for Python 3.12 and later, and this package targets 3.11.
            payload.append(memoryview(array.reshape(-1).view(np.uint8)))  # type: ignore[arg-type]
            offset += array.nbytes

    try:
        text = json.dumps(
            {"kind": kind, "meta": meta, "arrays": entries},
            ensure_ascii=False,
            allow_nan=False,
            separators=(",", ":"),
        )
    except (TypeError, ValueError, RecursionError) as exc:  # _check_json should catch these
        raise WireError("bad_header", f"meta cannot be written as JSON: {exc}") from exc
    header = text.encode("utf-8")
    header += b" " * _padding(_PREFIX.size + len(header))  # the payload starts 8-aligned
    if len(header) > 0xFFFFFFFF:
        raise WireError("bad_header", f"header is {len(header)} bytes; at most 2**32 - 1 fit")
    return b"".join([_PREFIX.pack(MAGIC, WIRE_VERSION, len(header)), header, *payload])


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # "1e999" parses as inf
        raise ValueError(f"{text} overflows a float")
    return value


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # Two readers could pick different copies of a repeated key, so a repeat is an error.
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {key!r} appears twice in one object")
        out[key] = value
    return out


def _parse_header(raw: memoryview) -> dict[str, Any]:
    try:
        header = json.loads(
            str(raw, "utf-8"),
            parse_constant=_reject_constant,
            parse_float=_finite_float,
            object_pairs_hook=_unique_keys,
        )
    except RecursionError as exc:
        raise WireError("bad_header", "header JSON is nested too deeply") from exc
    except ValueError as exc:  # UnicodeDecodeError and JSONDecodeError are both ValueErrors
        raise WireError("bad_header", f"header is not UTF-8 JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise WireError("bad_header", f"header must be a JSON object, got {type(header).__name__}")
    missing = _HEADER_FIELDS - header.keys()
    if missing:
        raise WireError("bad_header", f"header is missing field(s) {sorted(missing)}")
    unknown = header.keys() - _HEADER_FIELDS
    if unknown:
        raise WireError("bad_header", f"header has unknown field(s) {sorted(unknown)}")
    if not isinstance(header["kind"], str) or not header["kind"]:
        raise WireError("bad_header", f"header 'kind' must be a non-empty str: {header['kind']!r}")
    if not isinstance(header["meta"], dict):
        raise WireError("bad_header", f"header 'meta' must be an object: {header['meta']!r:.80}")
    if not isinstance(header["arrays"], list):
        raise WireError("bad_header", f"header 'arrays' must be a list: {header['arrays']!r:.80}")
    return header


def _is_count(value: object) -> bool:
    # bool is an int subclass, but `true` is not a size.
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _decode_array(index: int, entry: object, payload: memoryview) -> tuple[str, np.ndarray]:
    where = f"array #{index}"
    if not isinstance(entry, dict):
        raise WireError("bad_array", f"{where} must be a JSON object, got {entry!r:.80}")
    if entry.keys() != _ARRAY_FIELDS:
        raise WireError(
            "bad_array",
            f"{where} has fields {sorted(entry)}; expected exactly {sorted(_ARRAY_FIELDS)}",
        )
    name, dtype_name, shape = entry["name"], entry["dtype"], entry["shape"]
    offset, nbytes = entry["offset"], entry["nbytes"]
    if not isinstance(name, str) or not name:
        raise WireError("bad_array", f"{where} name must be a non-empty str, got {name!r:.80}")
    where = f"array #{index} ({name!r:.80})"
    if not isinstance(dtype_name, str) or dtype_name not in _WIRE_DTYPES:
        raise WireError(
            "bad_array",
            f"{where} has dtype {dtype_name!r:.80}; allowed: " + ", ".join(ALLOWED_DTYPES),
        )
    if not isinstance(shape, list) or len(shape) > _MAX_NDIM:
        raise WireError(
            "bad_array", f"{where} shape must be a list of at most {_MAX_NDIM} dims: {shape!r:.80}"
        )
    if not all(_is_count(dim) for dim in shape):
        raise WireError("bad_array", f"{where} shape has a negative or non-int dim: {shape!r:.80}")
    if not _is_count(offset) or not _is_count(nbytes):
        raise WireError(
            "bad_array",
            f"{where} offset and nbytes must be ints >= 0, got {offset!r:.40}, {nbytes!r:.40}",
        )
    dtype = _WIRE_DTYPES[dtype_name]
    # numpy refuses a shape like [0, 2**62, 2**62] even though it holds nothing.
    if math.prod(dim for dim in shape if dim) * dtype.itemsize > _MAX_BYTES:
        raise WireError("bad_array", f"{where} shape {shape} is larger than numpy can index")
    count = math.prod(shape)
    if count * dtype.itemsize != nbytes:
        raise WireError(
            "bad_array",
            f"{where} shape {shape} of {dtype_name} is {count * dtype.itemsize} bytes,"
            f" but nbytes says {nbytes}",
        )
    if offset + nbytes > len(payload):
        raise WireError(
            "bad_array",
            f"{where} spans bytes {offset}..{offset + nbytes} of a {len(payload)}-byte payload",
        )
    flat = np.frombuffer(payload, dtype=dtype, count=count, offset=offset if count else 0)
    array = flat.reshape(shape)
    array.flags.writeable = False  # a bytearray or writable memoryview would allow writes
    return name, array


def decode_message(data: bytes | bytearray | memoryview) -> Message:
    """Decode one frame without copying its arrays.

    Raises `WireError` for any malformed frame, and `TypeError` only when `data` is not a
    contiguous bytes-like object at all. The arrays view `data`: if it is a bytearray, later writes
    to it show through them.
    """
    try:
        view = memoryview(data).cast("B")
    except TypeError as exc:
        raise TypeError(
            f"decode_message needs contiguous bytes, got {type(data).__qualname__}"
        ) from exc
    if len(view) < _PREFIX.size:
        raise WireError(
            "truncated", f"frame is {len(view)} bytes; the fixed prefix alone is {_PREFIX.size}"
        )
    magic, version, header_len = _PREFIX.unpack_from(view)
    if magic != MAGIC:
        raise WireError("bad_magic", f"frame starts with {magic!r}, expected {MAGIC!r}")
    if version not in SUPPORTED_VERSIONS:
        raise WireError(
            "bad_version",
            f"frame is wire version {version}; this decoder reads version(s) "
            + ", ".join(map(str, SUPPORTED_VERSIONS)),
        )
    payload_start = _PREFIX.size + header_len
    if payload_start > len(view):
        raise WireError(
            "truncated",
            f"header length says {header_len} bytes, but only {len(view) - _PREFIX.size} follow"
            " the prefix",
        )
    header = _parse_header(view[_PREFIX.size : payload_start])
    payload = view[payload_start:]
    arrays: dict[str, np.ndarray] = {}
    for index, entry in enumerate(header["arrays"]):
        name, array = _decode_array(index, entry, payload)
        if name in arrays:
            raise WireError("bad_array", f"array #{index} repeats the name {name!r:.80}")
        arrays[name] = array
    return Message(kind=header["kind"], meta=header["meta"], arrays=arrays)


class RejectCounter:
    """Decodes frames for a node, counting rejections by reason instead of raising.

    A node calls `decode` on every frame it receives and reports `as_dict()` in its health
    heartbeat; a malformed frame costs a counter increment, never the node.
    """

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected: Counter[str] = Counter()

    def decode(self, data: bytes | bytearray | memoryview) -> Message | None:
        """Return the decoded message, or None (counted and logged at debug) if it was malformed."""
        try:
            message = decode_message(data)
        except WireError as exc:
            self.rejected[exc.reason] += 1
            logger.debug("rejected a frame (%s): %s", exc.reason, exc)
            return None
        self.accepted += 1
        return message

    def as_dict(self) -> dict[str, int]:
        """Counters for a heartbeat: "accepted", then "rejected_<reason>" for every reason."""
        return {"accepted": self.accepted} | {f"rejected_{r}": self.rejected[r] for r in REASONS}
