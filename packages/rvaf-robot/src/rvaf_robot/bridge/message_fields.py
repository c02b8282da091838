"""Declared message fields and the one encoder/decoder of every bridge message built from them.

A message class lists its fields once, in the order they travel (``fields``): ``Meta`` for a
scalar in the frame's JSON ``meta``, ``Array`` for a numpy array. ``FieldMessage`` reads that list
to encode an instance into one ``rvaf_core.wire`` frame and to decode a frame back, checking
every field; a class adds only what its fields cannot say (``check``, e.g. times that increase).

Array shapes are tuples of sizes: an int is fixed, ``None`` is any size, and a letter (``"N"``,
``"J"``) is any size that must be the same wherever the letter appears in the message.
Decoding raises ``MessageError`` with a reason code; ``Inbox`` counts them by reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Self

import numpy as np

from rvaf_core.wire import Message, encode_message

# Reasons a well-formed frame is still refused, beyond the codec's own (rvaf_core.wire.REASONS).
CONTENT_REASONS = ("wrong_kind", "bad_content", "unknown_sender")

ScalarKind = Literal["float", "int", "bool", "str", "dict"]
Size = int | str | None


class MessageError(ValueError):
    """A decoded frame whose content is not a valid message of the expected kind."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in CONTENT_REASONS:
            raise ValueError(f"unknown MessageError reason {reason!r}")
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Meta:
    """A scalar in the frame's meta: a float (ints accepted), int, bool, str or dict."""

    name: str
    kind: ScalarKind
    optional: bool = False  # left out of the frame when the attribute is None


@dataclass(frozen=True)
class Array:
    """A numpy array of one dtype, sent as that dtype, with a shape of sizes (module docstring)."""

    name: str
    dtype: str
    shape: tuple[Size, ...]


# What each scalar kind is sent as, and which Python types a decoded value may have.
_TO_WIRE = {"float": float, "int": int, "bool": bool, "str": lambda v: v, "dict": dict}
_ACCEPTED: dict[str, type | tuple[type, ...]] = {
    "float": (int, float),
    "int": int,
    "bool": bool,
    "str": str,
    "dict": dict,
}


def read_meta(message: Message, name: str, types: type | tuple[type, ...]) -> Any:
    """The meta value ``name``, of one of ``types`` (a bool is not a number), finite if a float."""
    if name not in message.meta:
        raise MessageError("bad_content", f"{message.kind} message lacks meta field {name!r}")
    value = message.meta[name]
    # bool is an int: a flag field must be a bool, a number field must not be one.
    is_bool = isinstance(value, bool)
    wants_bool = types is bool or (isinstance(types, tuple) and bool in types)
    if not isinstance(value, types) or (is_bool and not wants_bool):
        raise MessageError(
            "bad_content", f"{message.kind} meta {name!r} has the wrong type: {value!r:.60}"
        )
    if isinstance(value, float) and not math.isfinite(value):
        raise MessageError("bad_content", f"{message.kind} meta {name!r} is not finite")
    return value


def read_array(
    message: Message, name: str, dtype: str, shape: tuple[int | None, ...], *, finite: bool = True
) -> np.ndarray:
    """The array ``name`` (a read-only view into the frame), of ``dtype`` and ``shape``."""
    if name not in message.arrays:
        raise MessageError("bad_content", f"{message.kind} message lacks array {name!r}")
    array = message.arrays[name]
    if array.dtype.name != dtype:
        raise MessageError(
            "bad_content", f"{message.kind} array {name!r} is {array.dtype.name}, not {dtype}"
        )
    if len(array.shape) != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        raise MessageError(
            "bad_content", f"{message.kind} array {name!r} has shape {array.shape}, not {shape}"
        )
    if finite and array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise MessageError("bad_content", f"{message.kind} array {name!r} holds NaN or inf")
    return array


def check_kind(message: Message, kind: str) -> None:
    if message.kind != kind:
        raise MessageError("wrong_kind", f"expected a {kind!r} message, got {message.kind!r}")


def sender_of(message: Message) -> str:
    sender = message.meta.get("sender")
    if not isinstance(sender, str) or not sender:
        raise MessageError("bad_content", f"{message.kind} message carries no sender")
    return sender


class FieldMessage:
    """Base of a frozen dataclass message whose ``fields`` say how it travels."""

    kind: ClassVar[str]
    fields: ClassVar[tuple[Meta | Array, ...]]

    def encode(self, sender: str) -> bytes:
        """One wire frame of kind ``kind``; ``meta["sender"]`` names the sending node."""
        arrays: dict[str, np.ndarray] = {}
        meta: dict[str, Any] = {"sender": sender}
        for field in self.fields:
            value = getattr(self, field.name)
            if isinstance(field, Array):
                arrays[field.name] = np.asarray(value, field.dtype)
            elif value is not None or not field.optional:
                meta[field.name] = _TO_WIRE[field.kind](value)
        return encode_message(self.kind, arrays, meta)

    @classmethod
    def decode(cls, message: Message) -> Self:
        """The message a frame holds; ``MessageError`` names the first field that is wrong."""
        check_kind(message, cls.kind)
        sizes: dict[str, int] = {}
        values: dict[str, Any] = {}
        for field in sorted(cls.fields, key=lambda f: isinstance(f, Meta)):  # arrays first
            if isinstance(field, Array):
                shape = tuple(sizes.get(s) if isinstance(s, str) else s for s in field.shape)
                array = read_array(message, field.name, field.dtype, shape)
                for size, got in zip(field.shape, array.shape, strict=True):
                    if isinstance(size, str):
                        sizes.setdefault(size, got)
                values[field.name] = array.copy()  # the frame's buffer is not ours to keep
            elif field.optional and field.name not in message.meta:
                values[field.name] = None
            else:
                value = read_meta(message, field.name, _ACCEPTED[field.kind])
                values[field.name] = float(value) if field.kind == "float" else value
        decoded = cls(**values)
        decoded.check()
        return decoded

    def check(self) -> None:
        """Checks of a decoded message beyond its fields' types and shapes (none by default)."""
        return
