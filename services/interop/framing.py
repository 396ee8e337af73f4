"""SAPIENT framing: each message on TCP is a 4-byte little-endian length, then that many protobuf bytes.

:func:`encode_frame` writes one; :class:`FrameReader` splits a byte stream into frames
incrementally (any chunking: a frame may arrive one byte at a time or many in one read)
and refuses a length prefix above ``max_frame_bytes`` at once, before reading the body
(:class:`FrameTooLarge`: a 2 GB prefix costs nothing). :func:`parse_message` turns one
frame into a validated ``SapientMessage`` (:mod:`services.interop.validation`) or raises
a typed :class:`~services.interop.errors.MessageError`.
"""

from __future__ import annotations

import struct

from google.protobuf.empty_pb2 import Empty
from google.protobuf.message import DecodeError

from services.interop.errors import (
    FrameTooLarge,
    TruncatedFrame,
    UndecodableMessage,
    WrongMessageType,
)
from services.interop.sapient_pb.bsi_flex_335_v2_0.sapient_message_pb2 import SapientMessage
from services.interop.validation import check_message

__all__ = [
    "HEADER",
    "MAX_FRAME_BYTES",
    "FrameReader",
    "encode_frame",
    "encode_payload",
    "parse_message",
]

HEADER = struct.Struct("<I")  # unsigned 32-bit little-endian length of the protobuf bytes
MAX_FRAME_BYTES = 4 * 2**20  # no SAPIENT message of this site is near it (a Registration is ~2 KB)


def encode_payload(payload: bytes) -> bytes:
    """Length prefix + ``payload`` (already serialised protobuf bytes)."""
    return HEADER.pack(len(payload)) + payload


def encode_frame(msg: SapientMessage) -> bytes:
    """One message as a frame: 4-byte little-endian length, then ``msg.SerializeToString()``."""
    return encode_payload(msg.SerializeToString())


class FrameReader:
    """Incremental frame splitter for one connection.

    ``feed(data)`` returns the whole frames completed by ``data`` (payload bytes, without
    their prefix) and keeps any partial one. Raises :class:`FrameTooLarge` as soon as a
    prefix above ``max_frame_bytes`` is seen (the connection must then be closed: nothing
    after it can be framed). :meth:`close` raises :class:`TruncatedFrame` if the peer
    closed inside a frame.
    """

    def __init__(self, max_frame_bytes: int = MAX_FRAME_BYTES):
        self.max_frame_bytes = max_frame_bytes
        self._buf = bytearray()
        self._need: int | None = None  # body length of the frame being read, once its prefix is in
        self.frames = 0

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        pos, n = 0, len(buf)
        while True:
            if self._need is None:
                if n - pos < 4:
                    break
                (length,) = HEADER.unpack_from(buf, pos)
                if length > self.max_frame_bytes:
                    del buf[:]
                    raise FrameTooLarge(f"length prefix {length} bytes exceeds the limit of {self.max_frame_bytes}")
                self._need = length
                pos += 4
            if n - pos < self._need:
                break
            out.append(bytes(buf[pos:pos + self._need]))
            pos += self._need
            self._need = None
        if pos:
            del buf[:pos]
        self.frames += len(out)
        return out

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    def close(self) -> None:
        """The peer closed: a partial frame left over is a :class:`TruncatedFrame`."""
        if self._buf or self._need is not None:
            have, need = len(self._buf), self._need
            self._buf.clear()
            self._need = None
            raise TruncatedFrame(f"connection closed inside a frame ({have} bytes of "
                                 f"{'a 4-byte prefix' if need is None else f'{need} body bytes'})")


def parse_message(payload: bytes) -> SapientMessage:
    """One frame's bytes as a validated ``SapientMessage``; raises a typed ``MessageError``."""
    msg = SapientMessage()
    try:
        msg.ParseFromString(payload)
    except (DecodeError, RuntimeError, ValueError):  # upb raises DecodeError; be liberal
        try:  # well-formed protobuf of another type parses into Empty (as unknown fields)
            Empty().ParseFromString(payload)
        except (DecodeError, RuntimeError, ValueError):
            raise UndecodableMessage(f"{len(payload)} bytes that are not protobuf") from None
        raise WrongMessageType("protobuf, but not a SapientMessage (its fields do not fit)") from None
    check_message(msg)
    return msg
