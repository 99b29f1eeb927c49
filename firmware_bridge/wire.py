"""Wire timing in real time: a link's bytes leave at its baud rate, as from a UART.

:class:`WireLink` sits directly on a transport (under the recording spy) in a real-time session.
Writes are queued in a :class:`~firmware_bridge.pacing.BytePacer` and handed to the transport
when their last bit is due at the link's ``baud`` (10 bits a byte, 8N1), from an absolute
schedule; the device I/O thread (:mod:`firmware_bridge.device_io`) pumps them. So an 89-byte
Sagitta Solution takes 7.7 ms to arrive at 115200 baud, as over a real UART. A link with no
``baud`` (``mem://``, ``?baud=0``) or clocked by its own UART (``serial://``) gets a pacer-free
queue: bytes go out at the next pump.

Inbound bytes are admitted at most at the wire rate (a token bucket holding ``rx_burst_s`` of
wire time): what a flight computer sends faster than the wire could carry is read (so it
never blocks) but ignored, and counted in ``stats.bytes_ignored``. The transmit queue is bounded
(``capacity_s`` of wire time); a write that does not fit is dropped whole and counted in
``stats.writes_dropped``. Only the device I/O thread touches the transport; every call here is
made under the closed loop's lock.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from .link import BITS_PER_BYTE, Link, WrappedLink
from .pacing import BytePacer

__all__ = ["WireLink"]

PUMP_CHUNK_NS = 1_000_000
"""While a frame is on the wire the pump runs about once a millisecond (and at the frame's end)."""


class WireLink(WrappedLink):
    """``inner`` paced at ``inner.baud`` on the wall clock (see the module docstring)."""

    def __init__(self, inner: Link, *, capacity_s: float = 0.25, rx_burst_s: float = 0.1,
                 clock: Callable[[], int] = time.perf_counter_ns,
                 on_queued: Callable[[], None] | None = None) -> None:
        super().__init__(inner)
        self.baud = inner.baud
        self.capacity_s, self.rx_burst_s = capacity_s, rx_burst_s
        self._clock = clock
        self.on_queued = on_queued
        paced = inner.baud is not None and not inner.hardware_paced
        self._pacer: BytePacer | None = None
        self._queue = bytearray()
        if paced:
            rate = inner.baud / BITS_PER_BYTE  # bytes per second
            self._pacer = BytePacer(inner.write, inner.baud, BITS_PER_BYTE,
                                    capacity=max(256, int(rate * capacity_s)), clock=clock)
            self._rate_per_ns = rate / 1e9
            self._burst = max(256.0, rate * rx_burst_s)
        else:
            self._rate_per_ns = 0.0
            self._burst = 0.0
        self._tokens = self._burst
        self._t_tokens = clock()

    @property
    def paced(self) -> bool:
        return self._pacer is not None

    # -- outbound ----------------------------------------------------------------------------
    def write(self, data: bytes) -> int:
        self._check_open()
        if not data:
            return 0
        data = bytes(data)
        if self._pacer is not None:
            idle = not self._pacer.pending
            if not self._pacer.send(data):
                self.stats.writes_dropped += 1
                self.stats.bytes_dropped += len(data)
                return 0
        else:
            idle = not self._queue
            self._queue += data
        if idle and self.on_queued is not None:
            self.on_queued()
        return len(data)

    def pump(self) -> None:
        """Hand the transport every byte that is due (device I/O thread)."""
        if self._pacer is not None:
            self._pacer.pump()
        elif self._queue:
            data = bytes(self._queue)
            self._queue.clear()
            self.inner.write(data)

    def next_due_ns(self) -> int | None:
        """``perf_counter_ns`` value at which :meth:`pump` has bytes to release (None: nothing queued)."""
        if self._pacer is not None:
            return self._pacer.next_due_ns(PUMP_CHUNK_NS)
        return self._clock() if self._queue else None

    def backlog_ns(self) -> int:
        """How long the bytes already queued keep the wire busy from now."""
        if self._pacer is None:
            return 0
        return max(0, self._pacer.busy_until_ns() - self._clock())

    @property
    def pending(self) -> int:
        return self._pacer.pending if self._pacer is not None else len(self._queue)

    # -- inbound -----------------------------------------------------------------------------
    def read(self, size: int = 4096, timeout: float | None = None) -> bytes:
        data = self.inner.read(size, timeout)
        if not data or self._pacer is None:
            return data
        now = self._clock()
        self._tokens = min(self._burst, self._tokens + (now - self._t_tokens) * self._rate_per_ns)
        self._t_tokens = now
        take = min(len(data), int(self._tokens + 1e-6))
        self._tokens -= take
        if take < len(data):
            self.stats.bytes_ignored += len(data) - take
        return data[:take]
