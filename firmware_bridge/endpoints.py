"""Device endpoints: a protocol device model bound to a link and to the simulated spacecraft.

:class:`TrackerEndpoint` serves a star-tracker model (``SagittaDevice`` / ``ST16Device``) on
one link. :class:`WheelEndpoint` serves one or several emulated reaction wheels on one link:
every wheel sees every byte, and NSP addressing decides which one answers, so four wheels can
share one multi-drop port (RS-485 style) or have a port each. :class:`EmulatedWheel` binds one
``WheelDevice`` to a MuJoCo wheel joint: commands go to the wheel's mode controller, telemetry
comes from the simulated wheel (speed, motor current, a first-order winding temperature, bus
and logic voltages), the physical limits clip (logged) and an overspeed sets the fault flag.

Problems on the wire never raise: they are counted by the device model and reported here as
one log line naming the link and what happened (garbage, bad check, NACK, clipped command).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, fields

from .link import Link

__all__ = ["EmulatedWheel", "TrackerEndpoint", "WheelEndpoint", "WheelPhysics", "wheel_config_overrides"]

log = logging.getLogger("firmware_bridge")

_READ_CHUNK = 4096


def _report_counters(link: Link, what: str, before: object, after: object, skip: set[str]) -> None:
    """Log one line per counter of a stats dataclass that grew (bad input seen on the link)."""
    for f in fields(after):  # type: ignore[arg-type]
        if f.name in skip:
            continue
        grew = getattr(after, f.name) - getattr(before, f.name)
        if grew > 0:
            log.warning("[%s] %s: %d x %s", link.name, what, grew, f.name.replace("_", " "))


class TrackerEndpoint:
    """A tracker device model on one link; ``commands`` counts well-formed frames received.

    ``backlog_ns()`` (real time: the wire queue's ``WireLink.backlog_ns``) is how long the bytes
    already queued keep the wire busy; a request arriving while that exceeds ``max_reply_wait_s``
    is not answered (``replies_dropped``; its replies would only pile up behind the others): a
    flight computer flooding the link gets answers at wire speed. Pushed telemetry always goes.
    """

    _QUIET = {"frames_ok", "replies", "async_frames"}

    def __init__(self, name: str, link: Link, device, write: Callable[[bytes], int] | None = None, *,
                 backlog_ns: Callable[[], int] | None = None, max_reply_wait_s: float = 0.02) -> None:
        self.name = name
        self.link = link
        self.device = device
        self._write = write or link.write
        self._stats = device.stats
        self.commands = 0
        self.frames_out = 0
        self.backlog_ns = backlog_ns
        self.max_reply_wait_ns = int(max_reply_wait_s * 1e9)
        self.replies_dropped = 0

    def replace_device(self, device) -> None:
        """Swap in another device model (a power cycle: a fresh device in its bootloader)."""
        self.device = device
        self._stats = device.stats

    def service(self, t_ns: int) -> bool:
        """Answer whatever the flight computer sent; return True if bytes arrived."""
        data = self.link.read(_READ_CHUNK, timeout=0)
        if not data:
            return False
        for reply in self.device.receive(data, t_ns):
            if self.backlog_ns is not None and self.backlog_ns() > self.max_reply_wait_ns:
                self.replies_dropped += 1
                continue
            self._write(reply)
        stats = self.device.stats
        self.commands += stats.frames_ok - self._stats.frames_ok
        _report_counters(self.link, "tracker input dropped", self._stats, stats, self._QUIET)
        self._stats = stats
        return True

    def on_frame(self, report, t_ns: int) -> int:
        """Push the telemetry the device sends for one camera frame; return frames written."""
        frames = self.device.on_frame(report, t_ns) or []
        for frame in frames:
            self._write(frame)
        self.frames_out += len(frames)
        self._stats = self.device.stats
        return len(frames)


@dataclass(frozen=True)
class WheelPhysics:
    """Electrical/thermal constants of the emulated wheel (declared assumptions)."""

    torque_constant_nm_a: float = 0.03
    winding_resistance_ohm: float = 2.0
    thermal_resistance_k_w: float = 8.0
    thermal_time_constant_s: float = 300.0
    ambient_c: float = 20.0
    bus_voltage_v: float = 28.0
    vcc_v: float = 3.3
    idle_current_a: float = 0.05


class EmulatedWheel:
    """One ``WheelDevice`` driving MuJoCo wheel ``index`` of ``spacecraft``."""

    def __init__(self, device, spacecraft, index: int, physics: WheelPhysics = WheelPhysics()) -> None:
        n = len(spacecraft.config.wheels)
        if not 0 <= index < n:
            raise ValueError(f"wheel index must be in [0, {n - 1}], got {index}")
        self.device = device
        self.spacecraft = spacecraft
        self.index = index
        self.physics = physics
        self.config = spacecraft.config.wheels[index]
        self.temperature_c = physics.ambient_c
        self._t_thermal_ns: int | None = None
        self._command = device.command
        self._seen = device.stats
        self._rejected = self._seen.rejected_setpoint
        self._clipped = self._seen.clipped_setpoint
        self.writes = 0
        self.clipped = 0
        self.silent = False

    @property
    def label(self) -> str:
        return f"wheel 0x{self.device.address:02X} ({self.device.profile.name}, joint {self.index})"

    def telemetry(self, t_ns: int):
        from protocol.wheel import WheelTelemetry

        speed, motor, net = self.spacecraft.wheel_state(self.index)  # floats: no arrays per request
        p = self.physics
        current = math.copysign(abs(motor) / p.torque_constant_nm_a, motor) + math.copysign(
            p.idle_current_a, speed or 1.0) * (speed != 0.0)
        self._heat(t_ns, current)
        accel = net / self.config.inertia_kg_m2
        fault = abs(speed) >= 0.995 * self.config.max_speed_rad_s
        return WheelTelemetry(speed_rad_s=speed, current_a=current, temperature_c=self.temperature_c,
                              voltage_v=p.bus_voltage_v, vcc_v=p.vcc_v, accel_rad_s2=accel, fault=fault)

    def _heat(self, t_ns: int, current_a: float) -> None:
        p = self.physics
        if self._t_thermal_ns is not None and t_ns > self._t_thermal_ns:
            dt = (t_ns - self._t_thermal_ns) * 1e-9
            target = p.ambient_c + p.thermal_resistance_k_w * p.winding_resistance_ohm * current_a**2
            self.temperature_c += (target - self.temperature_c) * (1 - math.exp(-dt / p.thermal_time_constant_s))
        self._t_thermal_ns = t_ns

    def receive(self, data: bytes, t_ns: int, link: Link) -> list[bytes]:
        if self.silent:
            return []
        problems = self.device.problems
        replies = self.device.receive(data, t_ns, lambda: self.telemetry(t_ns))  # read only if asked
        command = self.device.command
        if command is not self._command:
            self._command = command
            self.writes += 1
            self._apply(command, link)
        if self.device.problems != problems:  # the full counters only when something was dropped
            self._report(link)
        return replies

    def _report(self, link: Link) -> None:
        after = self.device.stats
        rejected = after.rejected_setpoint - self._rejected
        clipped = after.clipped_setpoint - self._clipped
        if clipped:  # executed (clipped), so already counted in ``writes``
            self.clipped += clipped
            lim = self.device.limits
            log.warning("[%s] %s: clipped %d command(s) beyond the wheel's limits (%.6g N m, %.6g rad/s, "
                        "%.6g N m s) to those limits", link.name, self.label, clipped, lim.max_torque_nm,
                        lim.max_speed_rad_s, lim.max_momentum_nms)
        self._clipped = after.clipped_setpoint
        if rejected:
            self.writes += rejected
            log.warning("[%s] %s: NACKed %d command(s) with a setpoint that is NaN, infinite or in a mode "
                        "this wheel does not drive", link.name, self.label, rejected)
        self._rejected = after.rejected_setpoint
        _report_counters(link, f"{self.label} input dropped", self._seen, after,
                         {"frames_ok", "replies", "rejected_setpoint", "clipped_setpoint", "foreign_address", "nacks",
                          "garbage_bytes"})
        self._seen = after

    def _apply(self, command, link: Link) -> None:
        cfg = self.config
        limit = {"torque": cfg.max_torque_nm, "speed": cfg.max_speed_rad_s,
                 "momentum": cfg.max_speed_rad_s * cfg.inertia_kg_m2}.get(command.mode)
        if limit is not None and abs(command.setpoint) > limit:
            self.clipped += 1
            unit = {"torque": "N m", "speed": "rad/s", "momentum": "N m s"}[command.mode]
            log.warning("[%s] %s: %s setpoint %.6g %s beyond the wheel's %.6g %s; the wheel clips it",
                        link.name, self.label, command.mode, command.setpoint, unit, limit, unit)
        self.spacecraft.set_wheel_mode(self.index, command.mode, command.setpoint)


def wheel_config_overrides(profile_name: str) -> dict[str, float]:
    """The simulated rotor of a wheel device profile: ``WheelConfig`` fields (inertia, motor
    torque limit, speed limit) taken from the profile's limits, the single source
    (``protocol.wheel.PROFILES``). The session builds its :class:`emulator.sim.loop.Simulation` with
    these, so the motor that MuJoCo spins is the wheel the flight computer reads and commands."""
    from protocol.wheel import profile

    lim = profile(profile_name).limits
    return {"inertia_kg_m2": lim.inertia_kg_m2, "max_torque_nm": lim.max_torque_nm,
            "max_speed_rad_s": lim.max_speed_rad_s}


def simulated_wheel_limits(profile_name: str, wheel_config):
    """An emulated wheel's protocol limits: the profile's, which the simulated rotor was built
    from (:func:`wheel_config_overrides`). A spacecraft built otherwise (a custom rotor) keeps
    its own inertia and limits, so the flight computer still sees the one wheel that is simulated."""
    import dataclasses

    from protocol.wheel import profile

    lim = profile(profile_name).limits
    speed = wheel_config.max_speed_rad_s
    return dataclasses.replace(lim, inertia_kg_m2=wheel_config.inertia_kg_m2, max_torque_nm=wheel_config.max_torque_nm,
                               max_speed_rad_s=speed, max_momentum_nms=speed * wheel_config.inertia_kg_m2)


WHEEL_ADDRESS_STEP = 1  # wheel k answers at the profile's default address + k


def emulated_wheels(profile_name: str, spacecraft, indices: list[int]) -> list[EmulatedWheel]:
    """The emulated wheels ``indices`` of ``spacecraft`` speaking ``profile_name``, one NSP address each."""
    from protocol.wheel import profile
    from protocol.wheel_device import WheelDevice

    base = profile(profile_name).default_address
    return [
        EmulatedWheel(WheelDevice(profile_name, base + k * WHEEL_ADDRESS_STEP,
                                  limits=simulated_wheel_limits(profile_name, spacecraft.config.wheels[k])),
                      spacecraft, k)
        for k in indices
    ]


class WheelEndpoint:
    """One link shared by one or more wheels (NSP multi-drop: the address selects the wheel)."""

    def __init__(self, name: str, link: Link, wheels: list[EmulatedWheel],
                 write: Callable[[bytes], int] | None = None) -> None:
        addresses = [w.device.address for w in wheels]
        if len(set(addresses)) != len(addresses):
            raise ValueError(f"wheels on link {name!r} must have distinct NSP addresses, got {addresses}")
        self.name = name
        self.link = link
        self.wheels = wheels
        self._write = write or link.write
        self._garbage = 0

    def service(self, t_ns: int, prepare: Callable[[], None] | None = None) -> bool:
        """Feed what arrived to every wheel, write their replies; ``prepare`` runs first if bytes came."""
        data = self.link.read(_READ_CHUNK, timeout=0)
        if not data:
            return False
        if prepare is not None:
            prepare()
        first = self.wheels[0].device
        problems = first.problems
        for wheel in self._in_order(data):
            for reply in wheel.receive(data, t_ns, self.link):
                self._write(reply)
        if first.problems == problems:
            return True
        garbage = first.stats.garbage_bytes
        if garbage > self._garbage:
            log.warning("[%s] %d byte(s) of garbage outside NSP frames ignored", self.link.name,
                        garbage - self._garbage)
            self._garbage = garbage
        return True

    def _in_order(self, data: bytes) -> list[EmulatedWheel]:
        """The wheels in the order they take ``data``: when it is one whole frame addressed to one of
        them (a request on a half-duplex bus), that wheel first, so its reply goes out before the
        others have decoded the frame (each still sees every byte); otherwise the wheels' order."""
        wheels = self.wheels
        if (len(wheels) < 2 or len(data) < 4 or data[0] != 0xC0 or data[-1] != 0xC0
                or data.count(0xC0) != 2 or data[1] == 0xDB):
            return wheels
        for k, wheel in enumerate(wheels):
            if wheel.device.address == data[1]:
                return [wheel, *wheels[:k], *wheels[k + 1:]] if k else wheels
        return wheels

    def writes(self) -> list[int]:
        return [w.writes for w in self.wheels]
