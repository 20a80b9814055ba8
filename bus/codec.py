"""Codec: messages <-> bytes on the bus (msgpack) and in recordings (JSON).

The bus carries msgspec msgpack (compact, typed on decode, < 1 µs per state-sized message,
middleware notes §4); recordings carry JSON of the same fields so any MCAP tool decodes them.
Decoding validates against the message definition: a payload that fails raises
:class:`DecodeError`, which the engines count and drop (DESIGN §3).
"""

from __future__ import annotations

import struct
from functools import cache

import msgspec

from .messages import Msg, message_type

_ENC = msgspec.msgpack.Encoder()
_JENC = msgspec.json.Encoder()
_STAMP = struct.Struct("<q")


class DecodeError(ValueError):
    """A bus payload that does not decode or validate as its topic's message type."""


def encode(msg) -> bytes:
    """Bus bytes (msgpack) of a message (a Struct, or a dict / list of dicts for ``viz/*``)."""
    return _ENC.encode(msg)


def to_json(msg) -> bytes:
    """Recording bytes (JSON) of a message."""
    return _JENC.encode(msg)


@cache
def _decoder(typ: type):
    if typ is dict:
        return msgspec.msgpack.Decoder(dict | list[dict])
    return msgspec.msgpack.Decoder(typ)


@cache
def topic_type(topic: str) -> type:
    """Message type of a concrete topic; ``dict`` for Foxglove ``viz/*`` topics."""
    if topic.startswith("viz/"):
        return dict
    return message_type(topic)


def decode(topic: str, data: bytes, typ: type | None = None):
    """Decode and validate bus bytes of ``topic``. Raises :class:`DecodeError` naming the topic."""
    typ = typ or topic_type(topic)
    try:
        return _decoder(typ).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise DecodeError(f"{topic}: {e}") from None


#: what a raw decoder (:func:`raw_decoder`) raises on a payload :func:`decode` refuses
DECODE_ERRORS = (msgspec.DecodeError, msgspec.ValidationError)


def raw_encoder():
    """The ``message -> bytes`` function :func:`encode` applies, for hot paths."""
    return _ENC.encode


def raw_decoder(topic: str):
    """The ``bytes -> message`` function :func:`decode` applies for ``topic``, for hot paths that
    decode many samples of one topic: it raises one of :data:`DECODE_ERRORS` where
    :func:`decode` raises :class:`DecodeError`."""
    return _decoder(topic_type(topic)).decode


def roundtrip(topic: str, msg):
    """Encode then decode, as a message crossing the bus would (used by the in-process bus)."""
    return decode(topic, encode(msg))


def pack_stamp(ticks: int) -> bytes:
    """Zenoh attachment carrying a sample's stamp in base ticks (lets receivers filter
    samples they do not need without decoding them)."""
    return _STAMP.pack(ticks)


def unpack_stamp(att) -> int | None:
    if att is None:
        return None
    b = att.to_bytes() if hasattr(att, "to_bytes") else bytes(att)
    if len(b) != 8:
        return None
    return _STAMP.unpack(b)[0]


__all__ = ["DECODE_ERRORS", "DecodeError", "Msg", "decode", "encode", "pack_stamp", "raw_decoder", "raw_encoder", "roundtrip", "to_json", "topic_type", "unpack_stamp"]
