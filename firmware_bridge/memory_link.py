"""``mem://name`` — an in-process link pair, the default transport in tests.

The first ``open_link("mem://name")`` creates the pair and returns the emulator's end; the
second returns the flight computer's end; a third is refused (the "port" is in use) until both
ends are closed. The pair is a kernel socket pair (``socket.socketpair``), so it is selectable
exactly like a pty and detects a closed far end the same way, but it involves no device.
:func:`open_names` lists the names still open (tests check it is empty after each test).
"""

from __future__ import annotations

import select
import socket
import threading
import time
from urllib.parse import SplitResult

from .errors import LinkUnavailableError, UrlError
from .link import Link

__all__ = ["MemoryLink", "memory_pair", "open_names"]

_lock = threading.Lock()
_pending: dict[str, MemoryLink] = {}
_open: dict[str, list[MemoryLink]] = {}


def open_names() -> list[str]:
    """Names of ``mem://`` pairs that still have an open end."""
    with _lock:
        return sorted(_open)


class MemoryLink(Link):
    """One end of an in-process pair."""

    scheme = "mem"

    def __init__(self, sock: socket.socket, key: str, *, name: str | None, url: str) -> None:
        super().__init__(url, name)
        sock.setblocking(False)
        self._sock = sock
        self._key = key
        self._peer_gone = False

    @classmethod
    def from_url(cls, url: str, parts: SplitResult, options: dict[str, str], name: str | None) -> MemoryLink:
        key = parts.netloc + parts.path
        if not key:
            raise UrlError("mem URL needs a name, e.g. mem://tracker", link=name or url)
        if options:
            raise UrlError(f"mem URL takes no options, got {sorted(options)}", link=name or url)
        with _lock:
            if key in _pending:
                peer = _pending.pop(key)
                end = cls(peer._spare, key, name=name, url=url)
                del peer._spare
                _open[key].append(end)
                return end
            if key in _open:
                raise LinkUnavailableError(f"mem://{key} already has both ends open", link=name or url)
            a, b = socket.socketpair()
            end = cls(a, key, name=name, url=url)
            end._spare = b
            _pending[key] = end
            _open[key] = [end]
            return end

    _spare: socket.socket

    @property
    def connected(self) -> bool:
        with _lock:
            waiting = self._key in _pending and _pending[self._key] is self
        return not (self._closed or self._peer_gone or waiting)

    def fileno(self) -> int | None:
        return None if self._closed else self._sock.fileno()

    def _read_some(self, size: int, timeout_s: float) -> bytes:
        if self._peer_gone:
            time.sleep(min(timeout_s, 0.02))
            return b""
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        if not ready:
            return b""
        try:
            data = self._sock.recv(size)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:
            self._peer_gone = True
        return data

    def _write_some(self, data: bytes) -> int:
        if not self.connected:
            return 0
        try:
            return self._sock.send(data)
        except BlockingIOError:
            return 0
        except OSError:
            self._peer_gone = True
            return 0

    def _close(self) -> None:
        self._sock.close()
        with _lock:
            if _pending.get(self._key) is self:
                del _pending[self._key]
                self._spare.close()
            ends = _open.get(self._key, [])
            if self in ends:
                ends.remove(self)
            if not ends:
                _open.pop(self._key, None)


def memory_pair(name: str) -> tuple[MemoryLink, MemoryLink]:
    """Open both ends of ``mem://name``: (emulator end, flight-computer end)."""
    from .registry import open_link

    a = open_link(f"mem://{name}", name=name)
    b = open_link(f"mem://{name}", name=f"{name}-peer")
    assert isinstance(a, MemoryLink) and isinstance(b, MemoryLink)
    return a, b
