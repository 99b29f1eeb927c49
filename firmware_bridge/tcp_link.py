"""``tcp://host:port`` — a TCP server the flight computer connects to (raw bytes, no telnet).

It is what pyserial's ``socket://host:port`` client expects, so a flight computer using
``serial.serial_for_url("socket://127.0.0.1:PORT")`` connects unchanged. The server binds the
loopback interface unless a host is given explicitly (``tcp://0.0.0.0:PORT`` to expose it);
port 0 picks a free port (see ``port``). One client at a time: a new connection replaces the
old one, like re-plugging a cable; while no client is connected, output is dropped.
"""

from __future__ import annotations

import logging
import select
import socket
from urllib.parse import SplitResult

from .errors import LinkUnavailableError, UrlError
from .link import Link

__all__ = ["TcpLink"]

log = logging.getLogger("firmware_bridge")


class TcpLink(Link):
    """A listening TCP socket plus at most one accepted client."""

    scheme = "tcp"

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, name: str | None = None,
                 url: str | None = None) -> None:
        super().__init__(url or f"tcp://{host}:{port}", name)
        if not 0 <= port <= 65535:
            raise UrlError(f"port must be 0..65535, got {port}", link=self.name)
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._server.bind((host, port))
            self._server.listen(8)  # quick re-plugs queue instead of waiting out a SYN retry
        except OSError as exc:
            self._server.close()
            raise LinkUnavailableError(f"cannot listen on {host}:{port}: {exc} (port in use? choose another "
                                  "port or 0 for a free one)", link=self.name) from exc
        self._server.setblocking(False)
        self.host, self.port = self._server.getsockname()[:2]
        self._client: socket.socket | None = None

    @classmethod
    def from_url(cls, url: str, parts: SplitResult, options: dict[str, str], name: str | None) -> TcpLink:
        if options:
            raise UrlError(f"tcp URL takes no options, got {sorted(options)}", link=name or url)
        try:
            port = parts.port
        except ValueError as exc:
            raise UrlError(f"tcp port must be 0..65535: {exc}", link=name or url) from exc
        if port is None:
            raise UrlError("tcp URL needs a port, e.g. tcp://127.0.0.1:5000", link=name or url)
        return cls(parts.hostname or "127.0.0.1", port, name=name, url=url)

    @classmethod
    def adopt(cls, server_fd: int, client_fd: int | None, *, name: str, url: str) -> TcpLink:
        """A link around a listening socket (and its client) opened elsewhere (the device I/O
        process's copies)."""
        self = cls.__new__(cls)
        Link.__init__(self, url, name)
        self._server = socket.socket(fileno=server_fd)
        self._server.setblocking(False)
        self.host, self.port = self._server.getsockname()[:2]
        self._client = None
        if client_fd is not None:
            self._client = socket.socket(fileno=client_fd)
            self._client.setblocking(False)
        return self

    @property
    def description(self) -> str:
        return f"tcp {self.host}:{self.port} (pyserial: socket://{self.host}:{self.port})"

    def _accept(self) -> None:
        try:
            client, peer = self._server.accept()
        except (BlockingIOError, OSError):
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self._client is not None:
            self._client.close()
            log.warning("[%s] new flight-computer connection from %s replaces the old one", self.name, peer)
        else:
            log.info("[%s] flight computer connected from %s", self.name, peer)
        self._client = client
        self.stats.reconnects += 1

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
            self.stats.disconnects += 1
            log.warning("[%s] flight computer disconnected; waiting for it to reconnect", self.name)

    @property
    def connected(self) -> bool:
        if self._closed:
            return False
        self._accept()
        return self._client is not None

    def fileno(self) -> int | None:
        if self._closed:
            return None
        return (self._client or self._server).fileno()

    def _read_some(self, size: int, timeout_s: float) -> bytes:
        if not self.connected:
            ready, _, _ = select.select([self._server], [], [], timeout_s)
            if not ready or not self.connected:
                return b""
        assert self._client is not None
        ready, _, _ = select.select([self._client, self._server], [], [], timeout_s)
        if self._server in ready:
            self._accept()
        if self._client is None:
            return b""
        try:
            data = self._client.recv(size)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data and (self._client in ready):
            self._drop_client()
        return data

    def _write_some(self, data: bytes) -> int:
        if not self.connected:
            return 0
        assert self._client is not None
        try:
            return self._client.send(data)
        except BlockingIOError:
            return 0
        except OSError:
            self._drop_client()
            return 0

    def _close(self) -> None:
        if self._client is not None:
            self._client.close()
        self._server.close()
