"""SAPIENT link errors: every way a frame or a message is refused, each a type with a reason.

Hierarchy (``reason`` is the counter label; ``fatal`` says whether the TCP connection must
be closed, because the byte stream can no longer be split into frames)::

    SapientError
    ├── FramingError                fatal: the stream cannot be trusted after it
    │   ├── FrameTooLarge           length prefix above the limit (a 2 GB prefix, random bytes)
    │   └── TruncatedFrame          the peer closed the connection inside a frame
    └── MessageError                not fatal: the frame was whole, answer with a SAPIENT Error
        ├── UndecodableMessage      the frame is not a protobuf SapientMessage
        ├── WrongMessageType        valid protobuf, but not a SapientMessage (no content, unknown fields)
        ├── MissingMandatory        a field the standard marks is_mandatory is absent
        ├── InvalidIdentifier       a ULID / UUID field that is not one
        ├── InvalidValue            a value outside its range (latitude 95 deg, confidence 3, NaN)
        └── UnexpectedMessage       a valid message this role does not take now (a report before Registration)
"""

from __future__ import annotations

__all__ = [
    "FrameTooLarge",
    "FramingError",
    "InvalidIdentifier",
    "InvalidValue",
    "MessageError",
    "MissingMandatory",
    "SapientError",
    "TruncatedFrame",
    "UndecodableMessage",
    "UnexpectedMessage",
    "WrongMessageType",
]


class SapientError(Exception):
    """A refused frame or message; ``reason`` is its counter label."""

    reason = "error"
    fatal = False


class FramingError(SapientError):
    fatal = True


class FrameTooLarge(FramingError):
    reason = "too_large"


class TruncatedFrame(FramingError):
    reason = "truncated"


class MessageError(SapientError):
    """The frame was whole; the message in it is refused (a SAPIENT Error goes back)."""


class UndecodableMessage(MessageError):
    reason = "malformed"


class WrongMessageType(MessageError):
    reason = "wrong_type"


class MissingMandatory(MessageError):
    reason = "missing_mandatory"


class InvalidIdentifier(MessageError):
    reason = "bad_id"


class InvalidValue(MessageError):
    reason = "invalid"


class UnexpectedMessage(MessageError):
    reason = "unexpected"
