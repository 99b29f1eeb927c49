"""A session: a scenario's simulation, its links, its flight computer, one paced run.

:func:`run_session` is what ``stemu run`` / ``stemu demo`` call. It opens every link of the
scenario (printing each before the first frame), builds the device endpoints (each tracker head's
device on its own link, head 0 on ``tracker`` unless ``[[trackers]]`` names another; reaction
wheels on ``wheels`` — all of them multi-drop on one port — or on ``wheel0``, ``wheel1``, ...
one port each), starts the reference flight computer as a
separate process if the scenario asks for it, runs :class:`~firmware_bridge.closed_loop.ClosedLoop`
with the chosen pacer and returns a :class:`SessionSummary`.

``obc_in_process=True`` (lockstep, ``mem://`` links only) runs the same reference flight
computer in this process instead, on the links' far ends
(:mod:`firmware_bridge.reference_obc.in_process`): the same bytes and the same closed loop
without a process or a wall clock, which is how Monte Carlo campaigns fly.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from emulator.frames import xyzw_from_rotation
from firmware_bridge.closed_loop import ClosedLoop, LoopSummary
from firmware_bridge.endpoints import TrackerEndpoint, WheelEndpoint, emulated_wheels, wheel_config_overrides
from firmware_bridge.errors import BridgeError, UrlError
from firmware_bridge.io_process import IOProcess
from firmware_bridge.link import Link, innermost
from firmware_bridge.pacing import LockstepPacer, RealTimePacer
from firmware_bridge.reference_obc.in_process import InProcessObc, InProcessPacer
from firmware_bridge.registry import open_link
from firmware_bridge.spy_link import ByteListener, SpyLink
from firmware_bridge.stop import StopRequest
from firmware_bridge.timeline import fault_links, obc_schedule
from firmware_bridge.wire import WireLink

__all__ = ["DEFAULT_WHEEL_PROFILE", "SessionSummary", "far_end_link", "far_end_url", "obc_config", "run_session",
           "tracker_device", "tracker_endpoints", "unix_us", "wheel_links"]

log = logging.getLogger("firmware_bridge")

PACINGS = ("realtime", "lockstep")
DEFAULT_WHEEL_PROFILE = "rw4-12"
"""The wheel device a session emulates unless told otherwise (``protocol.wheel.PROFILES``)."""
MAX_REPLY_WAIT_S = 0.05
"""A request is left unanswered (counted) when the replies already queued keep the wire busy
longer than this: a flood gets answers at wire speed, a starved-then-woken device still answers
the few requests that queued up meanwhile."""
LOCKSTEP_OBC_PATIENCE_S = 600.0
LOCKSTEP_REFERENCE_REPLY_S = 60.0  # the emulator's wait for the reference flight computer's lockstep turn
"""In lockstep, the reference flight computer process waits this long (wall time) for a Solution
or a wheel's reply before it gives up (its own defaults, 10 s and 1 s, are for devices that pace
themselves); the emulator's own reply timeout still ends a run whose flight computer is stuck."""
IO_PRIORITY = 20
FRAME_PRIORITY: int | None = 10
CPU_ISOLATION = True
"""In real time with SCHED_FIFO granted: pin the frame process's real-time threads to one CPU and the
kernel's unbound workers (which carry pty bytes) to the others for the run, when permitted
(:class:`firmware_bridge.cpu_isolation.CpuIsolation`; ``stemu run --no-cpu-isolation`` turns it off)."""
"""The frame thread's SCHED_FIFO priority in real time (below the I/O thread's), when granted."""
FRAME_NICE: int | None = None
"""Instead (or, with both, for the frame thread's workers): a nice value in the normal policy.
A SCHED_FIFO frame thread starves the kernel worker that carries pty bytes (``bench/pty_latency.py``),
but in the normal policy the frame thread, preempted while it holds the interpreter lock, holds
up the device I/O thread instead: measured in BENCHMARKS.md (issue 16), FIFO stays the default."""
"""SCHED_FIFO priority the real-time device I/O thread asks for (it sleeps in select; its work
per wake-up is bounded by the wire rate)."""


@dataclass
class SessionSummary:
    scenario: str
    pacing: str
    links: dict[str, str] = field(default_factory=dict)
    loop: LoopSummary = field(default_factory=LoopSummary)
    obc_returncode: int | None = None
    final_pointing_error_arcsec: float | None = None

    @property
    def frames(self) -> int:
        return self.loop.frames

    @property
    def valid(self) -> int:
        return self.loop.valid

    @property
    def exit_status(self) -> int:
        """Conventional: 0, 1 after a lockstep timeout, 128 + signal number after a stop signal."""
        if self.loop.stopped_signum is not None:
            return 128 + self.loop.stopped_signum
        return 1 if self.loop.timed_out else 0

    def lines(self) -> list[str]:
        out = [f"scenario {self.scenario} ({self.pacing})"] + self.loop.lines()
        if self.final_pointing_error_arcsec is not None:
            out.append(f"final pointing error (truth vs target): {self.final_pointing_error_arcsec:.1f} arcsec")
        if self.obc_returncode is not None:
            how = ("stopped by the emulator at the end of the run" if self.obc_returncode == -15
                   else f"exit code {self.obc_returncode}")
            out.append(f"reference flight computer: {how}")
        return out


def unix_us(epoch_utc: str) -> int:
    dt = datetime.fromisoformat(epoch_utc.replace("Z", "+00:00"))
    return int(round(dt.timestamp() * 1e6))


def tracker_device(scenario, head=None):
    """A fresh tracker device model of ``head`` (a ``TrackerHead``; default head 0): in its
    bootloader, Camera parameter from the scenario (the heads share one frame clock)."""
    device = (head.config if head is not None else scenario.tracker).device
    if device == "sagitta":
        from firmware_bridge.timeline import camera_from_scenario
        from protocol.sagitta_device import SagittaDevice

        device = SagittaDevice(epoch_unix_us=unix_us(scenario.epoch_utc))
        camera_from_scenario(device, scenario)
        return device
    from protocol.st16_device import ST16Device

    return ST16Device()


def wheel_links(links: dict[str, Link], n_wheels: int) -> list[tuple[str, list[int]]]:
    """(link name, wheel indices) pairs: ``wheels`` carries all, ``wheelK`` carries wheel K."""
    out: list[tuple[str, list[int]]] = []
    if "wheels" in links:
        out.append(("wheels", list(range(n_wheels))))
    for k in range(n_wheels):
        if f"wheel{k}" in links:
            out.append((f"wheel{k}", [k]))
    covered = sorted(i for _, idx in out for i in idx)
    if out and covered != list(range(n_wheels)):
        raise UrlError(f"wheel links must cover each of the {n_wheels} wheels exactly once "
                       "(one 'wheels' link, or 'wheel0'..'wheelN'), got " + ", ".join(n for n, _ in out))
    return out


def far_end_url(link: Link) -> str:
    """What a flight-computer process opens to reach ``link`` (pty slave, socket:// URL)."""
    inner = link
    while hasattr(inner, "inner"):  # fault link -> spy -> transport
        inner = inner.inner
    if inner.scheme == "pty":
        return inner.device_path
    if inner.scheme == "tcp":
        return f"socket://127.0.0.1:{inner.port}"
    raise BridgeError(f"the reference flight computer runs in its own process and cannot reach a "
                      f"{inner.scheme}:// link; use pty:// or tcp://", link=link.name)


def tracker_endpoints(scenario, links: dict[str, Link], wires: dict | None = None,
                      **kwargs) -> tuple[TrackerEndpoint | None, dict[str, TrackerEndpoint]]:
    """Head 0's endpoint (None without its link) and the other heads' (head name -> endpoint),
    each on its own link with a fresh device of its kind."""
    out: dict[str, TrackerEndpoint] = {}
    for head in scenario.heads:
        if head.link not in links:
            continue
        wire = (wires or {}).get(head.link)
        out[head.name] = TrackerEndpoint(head.link, links[head.link], tracker_device(scenario, head),
                                         backlog_ns=wire.backlog_ns if wire is not None else None, **kwargs)
    first = out.pop(scenario.heads[0].name, None)
    return first, out


def obc_config(sim, addresses: list[int], profile: str, scenario) -> dict:
    sc = sim.spacecraft
    wheels = sc.config.wheels
    fc = scenario.flight_computer
    mode = {"hold": "hold", "slew": "slew", "detumble": "detumble"}.get(fc.controller, "hold")
    gains = {}
    if fc.max_rate_deg_s is not None:
        gains["max_rate_rad_s"] = math.radians(fc.max_rate_deg_s)
    if fc.k_att is not None:
        gains["k_att"] = fc.k_att
    out = {
        "inertia_kg_m2": (np.asarray(sc.inertia_body()) * fc.inertia_scale).tolist(),
        "wheel_axes_body": [list(w.axis_body) for w in wheels],
        "wheel_addresses": addresses,
        "wheel_profile": profile,
        "wheel_inertia_kg_m2": wheels[0].inertia_kg_m2 if wheels else 1e-3,
        "wheel_max_torque_nm": wheels[0].max_torque_nm if wheels else 0.0,
        "body_from_sensor_xyzw": xyzw_from_rotation(sc.body_from_sensor(scenario.tracker.sensor)).tolist(),
        **({"heads": [{"name": h.name, "body_from_sensor_xyzw": xyzw_from_rotation(
            sc.body_from_sensor(h.config.sensor)).tolist()} for h in scenario.heads]}
           if len(scenario.heads) > 1 else {}),
        "target_xyzw": list(fc.target_xyzw) if fc.target_xyzw is not None else None,
        "mode": "slew" if mode == "slew" and fc.target_xyzw is not None else mode,
        "schedule": obc_schedule(scenario, unix_us(scenario.epoch_utc)),
    }
    if gains:  # only when the scenario sets them: the other scenarios' configs stay as they were
        out["gains"] = gains
    return out


def far_end_link(link: Link) -> Link:
    """The flight computer's end of an in-process ``mem://`` link (opened here)."""
    inner = link
    while hasattr(inner, "inner"):  # fault link -> spy -> transport
        inner = inner.inner
    if inner.scheme != "mem":
        raise BridgeError(f"the in-process reference flight computer needs mem:// links, got {inner.url}",
                          link=link.name)
    return open_link(inner.url, name=f"{link.name}-obc")


def _in_process_obc(trackers: list[TrackerEndpoint], endpoints: list[WheelEndpoint], config: dict, stderr,
                    far_ends: list[Link], gyro_link: Link | None = None) -> InProcessObc:
    """The reference flight computer on the far ends of the links (wheel links as ``--wheels``)."""
    tracker_ends = [far_end_link(t.link) for t in trackers]
    far_ends.extend(tracker_ends)
    gyro_end = None
    if gyro_link is not None:
        gyro_end = far_end_link(gyro_link)
        far_ends.append(gyro_end)
    wheel_ends: list[Link] = []
    for ep in endpoints:
        end = far_end_link(ep.link)
        far_ends.append(end)
        wheel_ends += [end] * (len(ep.wheels) if len(endpoints) > 1 else 1)
    return InProcessObc(tracker_ends, wheel_ends, config, stderr=stderr if hasattr(stderr, "write") else None,
                        gyro=gyro_end)


def _spawn_obc(tracker_urls: list[str], wheel_urls: list[str], config: dict, stderr,
               gyro_url: str | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "firmware_bridge.reference_obc"]
    for url in tracker_urls:
        cmd += ["--tracker", url]
    for url in wheel_urls:
        cmd += ["--wheels", url]
    if gyro_url is not None:
        cmd += ["--gyro", gyro_url]
    cmd += ["--config", json.dumps(config)]
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    # its own session: a Ctrl-C at the terminal reaches the emulator only, which stops it cleanly
    return subprocess.Popen(cmd, stderr=stderr, stdout=subprocess.DEVNULL, env=env, start_new_session=True)


def run_session(scenario, links: dict[str, str] | None = None, pacing: str = "lockstep", *,
                duration_s: float | None = None, obc: str | None = None, wheel_profile: str = DEFAULT_WHEEL_PROFILE,
                listeners: list[ByteListener] | None = None,
                on_frame: Callable[[object, int], None] | None = None,
                reply_timeout_s: float | None = None, obc_stderr=None, obc_overrides: dict | None = None,
                print_links: Callable[[str], None] | None = print,
                on_event: Callable[[str, int, dict], None] | None = None,
                keep_images: bool = False, full_image_every: int | None = None, obc_in_process: bool = False,
                on_obc: Callable[[InProcessObc], None] | None = None, stop: StopRequest | None = None,
                io_priority: int | None = IO_PRIORITY, cpu_isolation: bool | None = None) -> SessionSummary:
    """Run ``scenario`` against its flight computer; ``links`` overrides the scenario's URLs.

    ``on_event(name, t_ns, fields)`` gets every timeline event and fault effect (a recorder's
    ``on_event``); ``keep_images`` keeps each frame's image in the ``FrameResult`` (a full frame
    at least every ``full_image_every`` frames: ``Simulation``); ``stop`` (set
    by a signal handler) ends the run cleanly at the next wait, with its summary.
    ``obc_in_process``: the reference flight computer runs in this process (lockstep, ``mem://``
    links); ``on_obc`` gets it before the first frame.
    In real time every link is put behind a :class:`~firmware_bridge.wire.WireLink` (bytes leave
    at the link's baud) served by the device I/O thread, which asks for SCHED_FIFO
    ``io_priority`` (``None``: never; refused without privileges: the normal scheduler).
    ``cpu_isolation`` (real time; default :data:`CPU_ISOLATION`): the frame threads on one CPU, the
    kernel's pty workers on the others, when permitted.
    """
    from emulator.sim.loop import Simulation

    if pacing not in PACINGS:
        raise ValueError(f"pacing must be one of {PACINGS}, got {pacing!r}")
    if obc_in_process and pacing != "lockstep":
        raise ValueError("the in-process reference flight computer runs in lockstep only, got pacing "
                         f"{pacing!r}")
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    urls = {**scenario.links, **(links or {})}
    kind = obc or scenario.flight_computer.kind
    # the simulated rotors are the wheel device's (one wheel: protocol.wheel.PROFILES)
    sim = Simulation(scenario, keep_images=keep_images, wheel=wheel_config_overrides(wheel_profile),
                     full_image_every=full_image_every)
    events = [on_event] if on_event is not None else []
    sim.event_listeners.extend(events)
    opened: dict[str, Link] = {}
    proc: subprocess.Popen | None = None
    in_process: InProcessObc | None = None
    far_ends: list[Link] = []
    summary = SessionSummary(scenario.name, pacing)
    loop_ref: list[ClosedLoop] = []

    def service_time_ns() -> int:  # the closed loop's service time (0 before it exists)
        return loop_ref[0].now_ns() if loop_ref else 0

    wires: dict[str, WireLink] = {}
    io_process: IOProcess | None = None
    try:
        for name, url in urls.items():
            link = open_link(url, name=name)
            if pacing == "realtime":
                link = wires[name] = WireLink(link)
            opened[name] = SpyLink(link, listeners, sim_time_ns=service_time_ns) if listeners else link
        opened = fault_links(scenario, opened, service_time_ns, events)
        tracker, heads = tracker_endpoints(scenario, opened, wires, max_reply_wait_s=MAX_REPLY_WAIT_S)
        if pacing == "realtime":  # started now, it serves by the time the flight computer talks
            io_process = IOProcess.for_endpoints([tracker, *heads.values()], priority=io_priority)
        n_wheels = len(sim.spacecraft.config.wheels)
        endpoints, addresses, wheel_urls = [], [], []
        for name, indices in wheel_links(opened, n_wheels):
            wheels = emulated_wheels(wheel_profile, sim.spacecraft, indices)
            addresses.extend(w.device.address for w in wheels)
            endpoints.append(WheelEndpoint(name, opened[name], wheels))
        gyros = []
        if scenario.gyro is not None and scenario.gyro.link in opened:
            from emulator.app.gyro import gyro_endpoint

            gyros.append(gyro_endpoint(scenario, opened[scenario.gyro.link], sim.spacecraft))
        if any(ev.event == "attitude_command" for ev in scenario.timeline) and kind != "reference":
            log.warning("timeline attitude_command events go to the reference flight computer only; "
                        "the %s flight computer does not get them", kind)
        head_devices = {h.link: h.config.device for h in scenario.heads}
        for name, link in opened.items():
            summary.links[name] = link.description
            if print_links is not None:
                device = (head_devices[name] if name in head_devices else
                          "stim210" if gyros and name == gyros[0].name else wheel_profile)
                baud = innermost(link).baud
                wire = f" ({baud} baud 8N1)" if baud and not innermost(link).hardware_paced else ""
                print_links(f"{name:8s} {device:8s} {link.url} -> {link.description}{wire}")
        if obc_in_process and kind != "reference":
            raise BridgeError(f"obc_in_process runs the reference flight computer; this run's is {kind!r}")
        if kind == "reference":
            if tracker is None or not endpoints:
                raise BridgeError(f"the reference flight computer needs a {scenario.heads[0].link!r} (tracker) "
                                  "link and wheel links")
            for k, head in enumerate(scenario.heads):
                if head.config.device != "sagitta":
                    where = "tracker.device" if not scenario.trackers else f"trackers[{k}].device ({head.name!r})"
                    raise BridgeError(f"the reference flight computer speaks Sagitta; set {where} = 'sagitta' "
                                      "(an ST-16 head needs your own flight computer: flight_computer.kind = "
                                      "'external')")
            cfg = obc_config(sim, sorted(addresses), wheel_profile, scenario)
            gyro_url = None
            if gyros:
                from emulator.app.gyro import gyro_obc_config

                cfg["gyro"] = gyro_obc_config(scenario, pacing)
                gyro_url = None if obc_in_process else far_end_url(gyros[0].link)
            if pacing == "lockstep" and not obc_in_process:
                # The process gives up after 10 s of *wall* time without a Solution, or 1 s without a
                # wheel's reply. In lockstep nothing answers while the emulator steps a frame, which can
                # take longer on a loaded machine (frame 0 while the process starts up; a first Numba
                # compilation: seen failing both ways under load): the process waits for it.
                cfg["solution_timeout_s"] = cfg["wheel_timeout_s"] = LOCKSTEP_OBC_PATIENCE_S
            cfg.update(obc_overrides or {})
            if obc_in_process:
                in_process = _in_process_obc([tracker, *heads.values()], endpoints, cfg, obc_stderr, far_ends,
                                             gyros[0].link if gyros else None)
                if on_obc is not None:
                    on_obc(in_process)
            else:
                for ep in endpoints:
                    wheel_urls += [far_end_url(ep.link)] * (len(ep.wheels) if len(endpoints) > 1 else 1)
                proc = _spawn_obc([far_end_url(t.link) for t in [tracker, *heads.values()]], wheel_urls, cfg,
                                  obc_stderr, gyro_url)
        timeout = reply_timeout_s or scenario.flight_computer.reply_timeout_s
        if proc is not None and pacing == "lockstep" and reply_timeout_s is None:
            # Our own flight computer process always answers in the end; on a loaded machine its
            # turn (a process descheduled for seconds) outlasted 5 s (seen at load 12). A user's
            # flight computer keeps the scenario's figure.
            timeout = max(timeout, LOCKSTEP_REFERENCE_REPLY_S)
        if in_process is not None:
            pacer: LockstepPacer | RealTimePacer = InProcessPacer(in_process, timeout)
        else:
            pacer = LockstepPacer(timeout) if pacing == "lockstep" else RealTimePacer(
                priority=FRAME_PRIORITY if io_priority is not None else None,
                nice=FRAME_NICE if io_priority is not None else None,
                isolate=CPU_ISOLATION if cpu_isolation is None else cpu_isolation)
        reply = None if kind != "none" else "none"
        # The first step also waits for the flight computer to start (unless told otherwise).
        first = reply_timeout_s if reply_timeout_s is not None else max(30.0, timeout)
        loop = ClosedLoop(sim, tracker, endpoints, pacer, reply=reply, on_frame=on_frame,
                          first_reply_timeout_s=first, device_factory=lambda: tracker_device(scenario),
                          on_event=on_event, stop=stop, io_priority=io_priority if pacing == "realtime" else None,
                          gyros=gyros, heads=heads, io_process=io_process if io_process is not None else True)
        loop_ref.append(loop)
        summary.loop = loop.run()
        target = scenario.flight_computer.target_xyzw
        if target is not None:
            from scipy.spatial.transform import Rotation

            err = sim.spacecraft.attitude() * Rotation.from_quat(target).inv()
            summary.final_pointing_error_arcsec = float(err.magnitude() * 180 / math.pi * 3600)
    finally:
        if io_process is not None:
            io_process.stop()  # (the loop stopped it already unless it never ran)
        if proc is not None:
            proc.terminate()
            try:
                summary.obc_returncode = proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                summary.obc_returncode = proc.wait()
        for link in [*opened.values(), *far_ends]:
            link.close()
    return summary
