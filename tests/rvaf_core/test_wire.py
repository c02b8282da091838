"""The wire codec: round trips, every rejection reason, and fuzzing that only WireError escapes."""

from __future__ import annotations

import dataclasses
import json
import struct

import numpy as np
import pytest

from rvaf_core.wire import (
    ALLOWED_DTYPES,
    MAGIC,
    REASONS,
    WIRE_VERSION,
    Message,
    RejectCounter,
    WireError,
    decode_message,
    encode_message,
)


def _frame(header: object, payload: bytes = b"", *, version: int = WIRE_VERSION) -> bytes:
    """A frame built by hand, so that a test can put anything in its header."""
    raw = header if isinstance(header, bytes) else json.dumps(header).encode()
    return MAGIC + struct.pack("<HI", version, len(raw)) + raw + payload


def _header(frame: bytes) -> dict:
    (length,) = struct.unpack_from("<I", frame, 6)
    return json.loads(frame[10 : 10 + length])


def _payload(frame: bytes) -> bytes:
    (length,) = struct.unpack_from("<I", frame, 6)
    return frame[10 + length :]


def _sample(dtype: str, shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if dtype == "bool":
        return rng.random(shape) < 0.5
    if dtype.startswith("float"):
        return rng.standard_normal(shape).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, dtype=dtype, endpoint=True)


def _camera_frame() -> bytes:
    rng = np.random.default_rng(1)
    return encode_message(
        "camera_frame",
        {
            "rgb": rng.integers(0, 256, (128, 128, 3), dtype=np.uint8),
            "depth": rng.random((128, 128), dtype=np.float32),
            "K": np.eye(3),
        },
        {"camera": "wrist", "t": 12.5},
    )


# --- round trips ------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(), (0,), (1,), (7,), (2, 3, 4), (0, 5), (3, 0, 2)])
@pytest.mark.parametrize("dtype", ALLOWED_DTYPES)
def test_every_dtype_and_shape_round_trips(dtype: str, shape: tuple[int, ...]) -> None:
    array = _sample(dtype, shape)
    out = decode_message(encode_message("test", {"a": array})).arrays["a"]
    assert out.dtype == np.dtype(dtype)
    assert out.shape == shape
    np.testing.assert_array_equal(out, array)


def test_image_and_depth_round_trip_as_read_only_zero_copy_views() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    depth = rng.random((128, 128), dtype=np.float32)
    flag = np.array(True)
    frame = encode_message("camera_frame", {"flag": flag, "rgb": rgb, "depth": depth})
    message = decode_message(frame)

    assert message.kind == "camera_frame"
    assert list(message.arrays) == ["flag", "rgb", "depth"]  # frame order is kept
    np.testing.assert_array_equal(message.arrays["rgb"], rgb)
    np.testing.assert_array_equal(message.arrays["depth"], depth)
    assert message.arrays["flag"].shape == ()
    frame_bytes = np.frombuffer(frame, dtype=np.uint8)
    for array in message.arrays.values():
        assert not array.flags.writeable
        assert np.shares_memory(array, frame_bytes)  # a view, not a copy
    with pytest.raises(ValueError, match="read-only"):
        message.arrays["rgb"][0, 0, 0] = 1


def test_layout_matches_the_spec() -> None:
    frame = _camera_frame()
    assert frame[:4] == b"RVAF"
    assert struct.unpack_from("<H", frame, 4) == (1,)
    (length,) = struct.unpack_from("<I", frame, 6)
    assert (10 + length) % 8 == 0  # the payload starts aligned
    header = _header(frame)
    assert set(header) == {"kind", "meta", "arrays"}
    payload = _payload(frame)
    for entry in header["arrays"]:
        assert set(entry) == {"name", "dtype", "shape", "offset", "nbytes"}
        assert entry["offset"] % 8 == 0
    rgb = next(e for e in header["arrays"] if e["name"] == "rgb")
    assert (rgb["dtype"], rgb["shape"], rgb["nbytes"]) == ("uint8", [128, 128, 3], 128 * 128 * 3)
    K = next(e for e in header["arrays"] if e["name"] == "K")
    raw = payload[K["offset"] : K["offset"] + K["nbytes"]]
    np.testing.assert_array_equal(np.frombuffer(raw, "<f8").reshape(3, 3), np.eye(3))


def test_meta_round_trips() -> None:
    meta = {
        "camera": "wrist",
        "t": 1712345678.25,
        "n": -3,
        "ok": True,
        "none": None,
        "nested": {"list": [1, 2.5, "x", [], {}], "ünïcode": "日本"},
    }
    message = decode_message(encode_message("m", {}, meta))
    assert message.meta == meta
    assert message.arrays == {}
    assert decode_message(encode_message("m", {})).meta == {}
    assert decode_message(encode_message("m", {}, {"size": (2, 3)})).meta == {"size": [2, 3]}


def test_big_endian_and_non_contiguous_input_round_trip_to_equal_values() -> None:
    values = np.arange(24, dtype=np.float64).reshape(4, 6) - 7.25
    inputs = {
        "be_f8": values.astype(">f8"),
        "be_i4": values.astype(">i4"),
        "be_u2_0d": np.array(513, dtype=">u2"),
        "be_f2": values.astype(">f2"),
        "strided": values[::2, ::3],
        "transposed": values.astype(">f4").T,
    }
    out = decode_message(encode_message("m", inputs)).arrays
    for name, array in inputs.items():
        assert out[name].dtype == array.dtype.newbyteorder("<"), name
        assert out[name].dtype.byteorder in "<=|"
        np.testing.assert_array_equal(out[name], array, err_msg=name)


def test_writable_buffers_decode_to_read_only_arrays() -> None:
    frame = bytearray(_camera_frame())
    for data in (frame, memoryview(frame)):
        message = decode_message(data)
        assert not message.arrays["rgb"].flags.writeable


def test_message_is_frozen_and_its_repr_is_short() -> None:
    message = decode_message(_camera_frame())
    with pytest.raises(dataclasses.FrozenInstanceError):
        message.kind = "other"  # type: ignore[misc]
    assert "rgb: uint8[128, 128, 3]" in repr(message)
    assert len(repr(message)) < 300


# --- what encode refuses ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (np.array([object()], dtype=object), "'bad' has dtype '\\|O'"),
        (np.array(["ab"]), "'bad' has dtype '<U2'"),
        (np.array([b"ab"]), "'bad' has dtype '\\|S2'"),
        (np.array([1 + 2j]), "complex128"),
        (np.array(["2024-01-01"], dtype="datetime64[D]"), "datetime64"),
        (np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4")]), "'bad' has dtype"),
        (np.zeros(2, dtype="V8"), "'bad' has dtype"),
        ([1, 2, 3], "'bad' is a list"),
    ],
)
def test_encode_rejects_what_cannot_travel(value: object, match: str) -> None:
    with pytest.raises(WireError, match=match) as info:
        encode_message("m", {"ok": np.zeros(2), "bad": value})  # type: ignore[dict-item]
    assert info.value.reason == "bad_array"


@pytest.mark.parametrize(
    ("kind", "meta", "match"),
    [
        ("", None, "kind must be"),
        (3, None, "kind must be"),
        ("m", [1], "meta must be a mapping"),
        ("m", {"x": np.float32(1.0)}, r"meta\['x'\] is a numpy.float32"),
        ("m", {"x": [1, float("nan")]}, r"meta\['x'\]\[1\] is nan"),
        ("m", {"x": {1: 2}}, r"meta\['x'\] has key 1"),
        ("m", {"x": {1, 2}}, "is a builtins.set"),
    ],
)
def test_encode_rejects_bad_kind_and_meta(kind: object, meta: object, match: str) -> None:
    with pytest.raises(WireError, match=match) as info:
        encode_message(kind, {}, meta)  # type: ignore[arg-type]
    assert info.value.reason == "bad_header"


def test_encode_rejects_circular_meta() -> None:
    meta: dict = {}
    meta["self"] = meta
    with pytest.raises(WireError, match="circular") as info:
        encode_message("m", {}, meta)
    assert info.value.reason == "bad_header"


def test_wire_error_is_a_value_error_with_a_known_reason() -> None:
    assert issubclass(WireError, ValueError)
    with pytest.raises(ValueError, match="unknown WireError reason"):
        WireError("oops", "message")


# --- what decode refuses ----------------------------------------------------------------------

_GOOD_ENTRY = {"name": "a", "dtype": "float32", "shape": [2, 2], "offset": 0, "nbytes": 16}


def _with_entry(**changes: object) -> bytes:
    entry = {**_GOOD_ENTRY, **changes}
    return _frame({"kind": "k", "meta": {}, "arrays": [entry]}, bytes(16))


@pytest.mark.parametrize(
    ("data", "reason", "match"),
    [
        (b"", "truncated", "frame is 0 bytes"),
        (b"RVAF\x01\x00\x00", "truncated", "frame is 7 bytes"),
        (b"XVAF" + bytes(6), "bad_magic", "starts with b'XVAF'"),
        (_frame({}, version=2), "bad_version", "version 2; this decoder reads version.* 1"),
        (_frame({}, version=0), "bad_version", "version 0"),
        (_frame(b"{}")[:-1], "truncated", "header length says 2 bytes, but only 1"),
        (_frame(b"{not json"), "bad_header", "not UTF-8 JSON"),
        (_frame(b'{"kind": "\xff"}'), "bad_header", "not UTF-8 JSON"),
        (_frame(b"[" * 100_000 + b"]" * 100_000), "bad_header", "nested too deeply"),
        (_frame(b'{"kind":"k","kind":"j","meta":{},"arrays":[]}'), "bad_header", "twice"),
        (_frame(b'{"kind":"k","meta":{"x":NaN},"arrays":[]}'), "bad_header", "NaN"),
        (_frame(b'{"kind":"k","meta":{"x":1e999},"arrays":[]}'), "bad_header", "overflows"),
        (
            _frame(b'{"kind":"k","meta":{"x":' + b"9" * 5000 + b'},"arrays":[]}'),
            "bad_header",
            "limit",
        ),
        (_frame([1, 2]), "bad_header", "must be a JSON object, got list"),
        (_frame({"kind": "k", "meta": {}}), "bad_header", r"missing field\(s\) \['arrays'\]"),
        (_frame({"kind": "k", "meta": {}, "arrays": [], "x": 1}), "bad_header", "unknown"),
        (_frame({"kind": 1, "meta": {}, "arrays": []}), "bad_header", "'kind' must be"),
        (_frame({"kind": "k", "meta": [], "arrays": []}), "bad_header", "'meta' must be"),
        (_frame({"kind": "k", "meta": {}, "arrays": {}}), "bad_header", "'arrays' must be"),
        (_frame({"kind": "k", "meta": {}, "arrays": [1]}), "bad_array", "#0 must be a JSON"),
        (_with_entry(extra=1), "bad_array", "expected exactly"),
        (_with_entry(name=""), "bad_array", "name must be"),
        (_with_entry(dtype="object"), "bad_array", "dtype 'object'"),
        (_with_entry(dtype="<f4"), "bad_array", "dtype '<f4'"),
        (_with_entry(dtype=["float32"]), "bad_array", "dtype"),
        (_with_entry(shape=4), "bad_array", "shape must be a list"),
        (_with_entry(shape=[1] * 33), "bad_array", "at most 32 dims"),
        (_with_entry(shape=[-2, -2]), "bad_array", "negative or non-int"),
        (_with_entry(shape=[2, 2.0]), "bad_array", "negative or non-int"),
        (_with_entry(shape=[True, 4]), "bad_array", "negative or non-int"),
        (_with_entry(shape=[0, 2**62, 2**62], nbytes=0), "bad_array", "larger than numpy"),
        (_with_entry(shape=[2, 3]), "bad_array", "is 24 bytes, but nbytes says 16"),
        (_with_entry(offset=-8), "bad_array", "must be ints >= 0"),
        (_with_entry(nbytes="16"), "bad_array", "must be ints >= 0"),
        (_with_entry(offset=8), "bad_array", r"spans bytes 8\.\.24 of a 16-byte payload"),
        (
            _frame({"kind": "k", "meta": {}, "arrays": [_GOOD_ENTRY, _GOOD_ENTRY]}, bytes(16)),
            "bad_array",
            "repeats the name 'a'",
        ),
    ],
)
def test_decode_rejects_malformed_frames(data: bytes, reason: str, match: str) -> None:
    with pytest.raises(WireError, match=match) as info:
        decode_message(data)
    assert info.value.reason == reason


def test_every_reason_is_reachable() -> None:
    counter = RejectCounter()
    for data in [
        b"",
        b"NOPE" + bytes(6),
        _frame({}, version=9),
        _frame(b"x"),
        _with_entry(shape=[9]),
    ]:
        assert counter.decode(data) is None
    assert set(counter.rejected) == set(REASONS)


def test_decode_rejects_non_bytes_with_type_error() -> None:
    with pytest.raises(TypeError, match="contiguous bytes"):
        decode_message("RVAF")  # type: ignore[arg-type]


# --- the node's view --------------------------------------------------------------------------


def test_reject_counter_counts_and_never_raises() -> None:
    counter = RejectCounter()
    good = _camera_frame()
    assert isinstance(counter.decode(good), Message)
    assert counter.decode(good[:50]) is None
    assert counter.decode(b"garbage!!!") is None
    assert counter.decode(_frame({}, version=3)) is None
    stats = counter.as_dict()
    assert stats["accepted"] == 1
    assert stats["rejected_truncated"] == 1
    assert stats["rejected_bad_magic"] == 1
    assert stats["rejected_bad_version"] == 1
    assert stats["rejected_bad_header"] == 0


# --- fuzzing: any byte string decodes or raises WireError, nothing else -------------------------


def _decodes_or_wire_error(data: bytes) -> None:
    reason = None
    try:
        message = decode_message(data)
    except WireError as exc:
        reason = exc.reason
    if reason is not None:
        assert reason in REASONS
        return
    for array in message.arrays.values():  # a success must be usable, too
        assert not array.flags.writeable
        array.copy()  # every byte it claims is readable


def test_truncation_at_every_length_is_rejected() -> None:
    frame = encode_message("m", {"a": np.arange(5, dtype=np.int16), "b": np.ones((2, 2))}, {"k": 1})
    decode_message(frame)
    for length in range(len(frame)):
        with pytest.raises(WireError):
            decode_message(frame[:length])


def test_random_byte_flips_only_raise_wire_error() -> None:
    rng = np.random.default_rng(1234)
    frames = [
        encode_message("m", {"a": np.arange(5, dtype=np.int16), "z": np.zeros((0, 3))}, {"k": 1}),
        encode_message("m", {"s": np.array(2.5, dtype=np.float16)}),
    ]
    for frame in frames:
        for _ in range(3000):
            data = bytearray(frame)
            for position in rng.integers(0, len(data), size=rng.integers(1, 4)):
                data[position] = rng.integers(0, 256)
            _decodes_or_wire_error(bytes(data))
    for _ in range(500):  # and bytes that were never a frame
        _decodes_or_wire_error(rng.bytes(int(rng.integers(0, 64))))
        _decodes_or_wire_error(MAGIC + b"\x01\x00" + rng.bytes(int(rng.integers(0, 64))))


_ODD_VALUES = [None, True, False, -1, 0, 1.5, 2**70, "", "x", "float32", [], {}, [-1], [True]]
_ODD_VALUES += [[2**62, 2**62, 0], [[1]], {"a": 1}]


@pytest.mark.parametrize("field", ["kind", "meta", "arrays"])
def test_odd_header_values_only_raise_wire_error(field: str) -> None:
    frame = encode_message("m", {"a": np.arange(4, dtype=np.uint8)})
    for value in _ODD_VALUES:
        header = _header(frame) | {field: value}
        _decodes_or_wire_error(_frame(header, _payload(frame)))


@pytest.mark.parametrize("field", sorted(_GOOD_ENTRY))
def test_odd_array_entry_values_only_raise_wire_error(field: str) -> None:
    for value in _ODD_VALUES:
        _decodes_or_wire_error(_with_entry(**{field: value}))
