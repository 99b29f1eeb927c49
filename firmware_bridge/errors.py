"""The firmware bridge's error tree.

Every error raised by :mod:`firmware_bridge` derives from :class:`BridgeError`. Errors name
the link (``link``: the user's link name or URL) and say how to fix the problem::

    Exception
    └── BridgeError                   base: ``link`` names the link or URL
        ├── LinkError                 a transport problem
        │   ├── LinkUnavailableError       cannot open: no such device, port in use, permission denied
        │   ├── LinkClosedError            the link was closed locally (read/write after close)
        │   └── LinkTimeoutError           a blocking read/exchange did not complete in time
        ├── UrlError (ValueError)     a link URL that cannot be parsed or has bad options
        │   └── UnknownSchemeError    the URL scheme is not in the registry
        ├── BackendImportError        the scheme is known but its backend module failed to import
        └── LockstepTimeoutError           the flight computer did not finish a lockstep step in time

Foreign errors (``OSError``, ``serial.SerialException``, ``ImportError``) are re-raised as one
of these with ``from exc`` at the boundary where they happen (the backend modules).
"""

from __future__ import annotations

__all__ = [
    "BackendImportError",
    "BridgeError",
    "LinkClosedError",
    "LinkError",
    "LinkTimeoutError",
    "LinkUnavailableError",
    "LockstepTimeoutError",
    "UnknownSchemeError",
    "UrlError",
]


class BridgeError(Exception):
    """Base of all firmware-bridge errors; ``link`` names the link (name or URL)."""

    def __init__(self, message: str, *, link: str | None = None) -> None:
        super().__init__(f"[{link}] {message}" if link else message)
        self.link = link


class LinkError(BridgeError):
    """A transport problem on one link."""


class LinkUnavailableError(LinkError):
    """The link cannot be opened (no such device, port already in use, permission denied)."""


class LinkClosedError(LinkError):
    """The link was closed locally; it cannot be read or written any more."""


class LinkTimeoutError(LinkError):
    """A blocking read did not complete before its deadline."""


class UrlError(BridgeError, ValueError):
    """A link URL that cannot be parsed, or an option outside its accepted range."""


class UnknownSchemeError(UrlError):
    """The URL scheme is not one of the registered link schemes."""


class BackendImportError(BridgeError):
    """The URL scheme is known but the module implementing it could not be imported."""


class LockstepTimeoutError(BridgeError):
    """In lockstep, the flight computer did not send its per-step reply before the timeout."""

    def __init__(self, message: str, *, link: str | None = None, frame: int | None = None,
                 waited_s: float | None = None) -> None:
        super().__init__(message, link=link)
        self.frame = frame
        self.waited_s = waited_s
