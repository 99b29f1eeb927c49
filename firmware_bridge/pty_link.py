"""``pty://`` — a pseudo-terminal pair; the flight computer opens the slave side.

``pty://`` opens an ``os.openpty()`` pair in raw mode (no echo, no line discipline, 8 bit) and
publishes the slave path (``description``, e.g. ``/dev/pts/7``). ``pty:///tmp/stemu/sagitta``
also keeps a symbolic link at that path pointing to the slave, so a flight computer's
configuration need not change between runs; the link is replaced on open and removed on close.

The emulator holds only the master. When the flight computer closes its end the master reports
a hang-up: the link becomes ``connected == False``, output is dropped (as on an unplugged
cable) and the link resumes as soon as the slave is opened again; stale output queued across
the unplug is flushed on reconnect (input the flight computer sent since reopening is kept).
"""

from __future__ import annotations

import errno
import logging
import os
import select
import termios
import time
import tty
from pathlib import Path
from urllib.parse import SplitResult

from .errors import LinkUnavailableError, UrlError
from .link import Link

__all__ = ["PtyLink"]

log = logging.getLogger("firmware_bridge")

_HUP = select.POLLHUP | select.POLLERR | select.POLLNVAL


class PtyLink(Link):
    """A raw pseudo-terminal; ``device_path`` is the slave for the flight computer."""

    scheme = "pty"

    def __init__(self, symlink: str | os.PathLike[str] | None = None, *, name: str | None = None,
                 url: str | None = None) -> None:
        super().__init__(url or (f"pty://{symlink}" if symlink else "pty://"), name)
        try:
            master, slave = os.openpty()
        except OSError as exc:
            raise LinkUnavailableError(f"cannot allocate a pseudo-terminal: {exc}", link=self.name) from exc
        try:
            tty.setraw(slave, termios.TCSANOW)
            self.device_path = os.ttyname(slave)
        finally:
            os.close(slave)
        os.set_blocking(master, False)
        self._fd = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN | _HUP)
        self._was_connected = False
        self.symlink: Path | None = None
        if symlink:
            self._make_symlink(Path(symlink))

    @classmethod
    def from_url(cls, url: str, parts: SplitResult, options: dict[str, str], name: str | None) -> PtyLink:
        if parts.netloc:
            raise UrlError(f"pty URL takes no host, got {parts.netloc!r}; use pty:// or pty:///abs/path",
                           link=name or url)
        if options:
            raise UrlError(f"pty URL takes no options, got {sorted(options)}", link=name or url)
        return cls(parts.path or None, name=name, url=url)

    @classmethod
    def adopt(cls, fd: int, device_path: str, *, name: str, url: str, connected: bool) -> PtyLink:
        """A link around a master ``fd`` opened elsewhere (the device I/O process's copy; the
        opener keeps the symbolic link, if any)."""
        self = cls.__new__(cls)
        Link.__init__(self, url, name)
        os.set_blocking(fd, False)
        self.device_path, self._fd, self.symlink = device_path, fd, None
        self._poll = select.poll()
        self._poll.register(fd, select.POLLIN | _HUP)
        self._was_connected = connected
        return self

    def _make_symlink(self, path: Path) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.is_symlink():
                path.unlink()
            elif path.exists():
                raise LinkUnavailableError(f"{path} exists and is not a symbolic link; refusing to replace it",
                                      link=self.name)
            path.symlink_to(self.device_path)
        except OSError as exc:
            os.close(self._fd)
            raise LinkUnavailableError(f"cannot create symbolic link {path} -> {self.device_path}: {exc}",
                                  link=self.name) from exc
        self.symlink = path

    @property
    def description(self) -> str:
        if self.symlink is not None:
            return f"{self.symlink} -> {self.device_path}"
        return self.device_path

    def fileno(self) -> int | None:
        return None if self._closed else self._fd

    @property
    def connected(self) -> bool:
        if self._closed:
            return False
        events = self._poll.poll(0)
        now = not (events and events[0][1] & _HUP)
        if now != self._was_connected:
            self._transition(now)
        return now

    def _transition(self, now: bool) -> None:
        self._was_connected = now
        if now:
            # Drop only what was queued *for* the flight computer while it was away; bytes it has
            # already written since opening the port (its boot/subscribe) are real commands.
            termios.tcflush(self._fd, termios.TCOFLUSH)
            self.stats.reconnects += 1
            log.info("[%s] flight computer opened %s", self.name, self.device_path)
        else:
            self.stats.disconnects += 1
            log.warning("[%s] flight computer closed %s; output dropped until it reopens the port",
                        self.name, self.device_path)

    def _read_some(self, size: int, timeout_s: float) -> bytes:
        events = self._poll.poll(int(timeout_s * 1000 + 0.999))
        if not events:
            return b""
        if events[0][1] & select.POLLIN:
            try:
                return os.read(self._fd, size)
            except BlockingIOError:
                return b""
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
        if not self.connected:
            time.sleep(min(timeout_s, 0.02))
        return b""

    def _write_some(self, data: bytes) -> int:
        if not self.connected:
            return 0
        try:
            return os.write(self._fd, data)
        except BlockingIOError:
            log.warning("[%s] flight computer is not reading %s; dropped %d bytes",
                        self.name, self.device_path, len(data))
            return 0
        except OSError as exc:
            if exc.errno == errno.EIO:
                return 0
            raise

    def _close(self) -> None:
        if self.symlink is not None:
            try:
                if self.symlink.is_symlink() and os.readlink(self.symlink) == self.device_path:
                    self.symlink.unlink()
            except OSError:
                pass
        os.close(self._fd)
