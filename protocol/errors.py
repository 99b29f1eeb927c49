"""The protocol package's error tree.

Every error raised by :mod:`protocol` derives from :class:`ProtocolError`, which is
itself a :class:`ValueError` (bad input is a value error, project rule)::

    ValueError
    └── ProtocolError                 base: device, message id, offset, how to fix
        ├── FramingError              SLIP: bad escape, missing delimiter, oversized frame
        ├── ChecksumError             xxHash32 / CRC-16 mismatch (expected / actual)
        ├── LengthError               frame or payload too short / too long for its type
        ├── AddressError              frame addressed to another device
        ├── UnknownMessageError       command, parameter, telemetry, action or file id not known
        └── ParameterError            a field value outside its accepted range (NaN, not normalised...)

Device models (:mod:`protocol.sagitta_device`, :mod:`protocol.st16_device`,
:mod:`protocol.wheel_device`) catch these and answer as the real device would (status byte,
NACK or silence); they never let one escape.
"""

from __future__ import annotations

__all__ = [
    "AddressError",
    "ChecksumError",
    "FramingError",
    "LengthError",
    "ParameterError",
    "ProtocolError",
    "UnknownMessageError",
]


class ProtocolError(ValueError):
    """Base class of all protocol errors; carries structured context.

    ``device`` names the protocol ("sagitta", "nsp", "st16", "wheel"), ``message_id`` the
    command/parameter/telemetry id if known, ``offset`` a byte offset if relevant.
    """

    def __init__(
        self,
        message: str,
        *,
        device: str | None = None,
        message_id: int | None = None,
        offset: int | None = None,
    ) -> None:
        super().__init__(message)
        self.device = device
        self.message_id = message_id
        self.offset = offset


class FramingError(ProtocolError):
    """SLIP framing is broken: an escape byte (0xDB) not followed by 0xDC/0xDD, etc."""


class ChecksumError(ProtocolError):
    """The frame check (xxHash32 or CRC-16) does not match; ``expected``/``actual`` hold both."""

    def __init__(self, message: str, *, expected: int, actual: int, **kwargs: object) -> None:
        super().__init__(message, **kwargs)  # type: ignore[arg-type]
        self.expected = expected
        self.actual = actual


class LengthError(ProtocolError):
    """A frame or payload has the wrong length; ``expected``/``actual`` hold both."""

    def __init__(self, message: str, *, expected: str, actual: int, **kwargs: object) -> None:
        super().__init__(message, **kwargs)  # type: ignore[arg-type]
        self.expected = expected
        self.actual = actual


class AddressError(ProtocolError):
    """The frame is addressed to another device (normal on a shared bus)."""


class UnknownMessageError(ProtocolError):
    """A command, parameter, telemetry, action, file or mode id that this model does not know."""


class ParameterError(ProtocolError):
    """A field value outside its accepted range; the message names the field and the range."""
