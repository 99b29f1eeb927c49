"""Device drivers of the reference flight computer: pyserial + the project's ``protocol`` only.

:class:`SagittaClient` talks to the star tracker (boot, mounting, subscription, requests) and
turns the byte stream into messages with ``protocol.sagitta.SagittaReader``.
:class:`NspBus` is one serial port carrying one or more NSP wheels (multi-drop: each reply is
matched by its source address); :class:`NspWheel` is one wheel on it (INIT, PING, WRITE FILE
mode commands, READ FILE telemetry), like a flight software's wheel driver.
"""

from __future__ import annotations

import time
from collections import deque

import serial

from protocol import nsp, sagitta, wheel
from protocol.sagitta_params import Mounting, Subscription
from protocol.slip import SlipDecoder

__all__ = ["NspBus", "NspWheel", "SagittaClient", "WheelError"]


class WheelError(RuntimeError):
    """A wheel did not answer, or answered with a NACK."""


def open_port(url: str, baud: int) -> serial.Serial:
    """A pyserial port for a device path or a pyserial URL (``socket://host:port``)."""
    return serial.serial_for_url(url, baudrate=baud, timeout=READ_SLICE_S, write_timeout=1.0)


READ_SLICE_S = 0.05
"""Every read waits at most this long; the drivers loop until their own deadline. The port's
timeout is set once: pyserial re-applies the termios settings (two ioctls) on every change."""


class SagittaClient:
    """The tracker's driver on a pyserial port with a short read timeout (:func:`open_port`)."""

    def __init__(self, port: serial.Serial, address: int = sagitta.ADDRESS) -> None:
        self.port = port
        self.address = address
        self.reader = sagitta.SagittaReader()
        self.pending: deque = deque()

    def send(self, frame: bytes) -> None:
        self.port.write(frame)

    def _pump(self) -> None:
        first = self.port.read(1)
        if first:
            self.pending.extend(self.reader.feed(first + self.port.read(self.port.in_waiting)))

    def wait_for(self, predicate, timeout_s: float):
        """The first received message satisfying ``predicate`` (others stay queued), or None."""
        deadline = time.monotonic() + timeout_s
        while True:
            for msg in list(self.pending):
                if predicate(msg):
                    self.pending.remove(msg)
                    return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._pump()

    def command(self, frame: bytes, reply_type, timeout_s: float = 2.0):
        self.send(frame)
        return self.wait_for(lambda m: isinstance(m, reply_type), timeout_s)

    def boot(self) -> bool:
        reply = self.command(sagitta.encode_boot(1, address=self.address), sagitta.ActionReply)
        return reply is not None and reply.status == 0

    def set_parameter(self, param) -> bool:
        reply = self.command(sagitta.encode_set_parameter(param, address=self.address),
                             sagitta.SetParameterReply)
        return reply is not None and reply.status == 0

    def set_mounting(self, body_from_sensor_xyzw) -> bool:
        x, y, z, w = (float(c) for c in body_from_sensor_xyzw)
        return self.set_parameter(Mounting((w, x, y, z)))

    def subscribe(self, *tlm_ids: int) -> bool:
        return self.set_parameter(Subscription.of(*tlm_ids))

    def next_solution(self, timeout_s: float):
        """(SagittaSolution, unix_time_us, counter) of the next Solution telemetry, or None."""
        msg = self.wait_for(lambda m: isinstance(m, sagitta.TelemetryReply) and m.tlm_id == 24, timeout_s)
        if msg is None:
            return None
        return msg.value, msg.unix_time_us, msg.counter

    def version_program(self, timeout_s: float = 1.0) -> int | None:
        """The Version telemetry's ``program`` (1 bootloader, 2 application), or None."""
        reply = self.command(sagitta.encode_request_telemetry(2, address=self.address),
                             sagitta.TelemetryReply, timeout_s)
        if reply is None or reply.tlm_id != 2:
            return None
        return getattr(reply.value, "program", None)

    def request_solution(self, timeout_s: float = 1.0):
        self.send(sagitta.encode_request_telemetry(24, address=self.address))
        return self.next_solution(timeout_s)


class NspBus:
    """One serial port (short read timeout, :func:`open_port`) with one or more NSP devices on it."""

    def __init__(self, port: serial.Serial) -> None:
        self.port = port
        self.slip = SlipDecoder()
        self.crc_errors = 0

    def send(self, frames: list[bytes]) -> None:
        """Unacknowledged commands, back to back in one write (as a UART driver's DMA queue
        puts them on the wire); nothing comes back."""
        self.port.write(b"".join(frames))

    def transact(self, frame: bytes, address: int, timeout_s: float) -> nsp.NspMessage | None:
        self.port.write(frame)
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            first = self.port.read(1)
            if not first:
                continue
            for raw in self.slip.feed(first + self.port.read(self.port.in_waiting)):
                try:
                    msg = nsp.decode(raw)
                except ValueError:
                    self.crc_errors += 1
                    continue
                if msg.src == address and msg.dst == nsp.HOST_ADDRESS:
                    return msg


class NspWheel:
    def __init__(self, bus: NspBus, address: int, profile: str = "rw4-12", timeout_s: float = 1.0) -> None:
        self.bus = bus
        self.address = address
        self.profile = profile
        self.timeout_s = timeout_s

    def _transact(self, frame: bytes, what: str) -> nsp.NspMessage:
        reply = self.bus.transact(frame, self.address, self.timeout_s)
        if reply is None:
            raise WheelError(f"wheel 0x{self.address:02X}: no reply to {what} within {self.timeout_s} s")
        if not reply.ack:
            raise WheelError(f"wheel 0x{self.address:02X}: NACK to {what}")
        return reply

    def init(self) -> None:
        self._transact(wheel.encode_init(self.profile, address=self.address), "INIT")

    def ping(self) -> str:
        return self._transact(wheel.encode_ping(self.profile, address=self.address), "PING").data.decode(
            "ascii", "replace")

    def command(self, mode: str, value: float = 0.0) -> None:
        """WRITE FILE a mode and wait for the wheel's ACK."""
        self._transact(wheel.encode_write_mode(mode, value, self.profile, address=self.address),
                       f"WRITE FILE {mode} {value:.6g}")

    def command_frame(self, mode: str, value: float = 0.0) -> bytes:
        """The WRITE FILE of a mode with Poll = 0 (the wheel executes it without a reply): the
        cyclic torque command of a control loop, sent with :meth:`NspBus.send`."""
        return wheel.encode_write_mode(mode, value, self.profile, address=self.address, poll=False)

    def read(self, file: int) -> float:
        reply = self._transact(wheel.encode_read(file, self.profile, address=self.address), f"READ FILE 0x{file:02X}")
        got, value = wheel.decode_read_reply(reply)
        if got != file:
            raise WheelError(f"wheel 0x{self.address:02X}: asked for file 0x{file:02X}, got 0x{got:02X}")
        return value

    def speed(self) -> float:
        return self.read(0x15)
