"""The reference flight computer: a separate process, a worked example for your own.

    python -m firmware_bridge.reference_obc --tracker /dev/pts/7 --wheels /dev/pts/8 \\
        --config '{"inertia_kg_m2": [[12, 0, 0], [0, 10, 0], [0, 0, 8]], ...}'

Several tracker heads: one ``--tracker`` per head (head 0 first) and ``"heads"`` in the config, each
head's name and mount (``body_from_sensor_xyzw``), as a flight software's configuration table
holds them. Every head is booted, given its mounting (so each Solution is already q_i2b) and
subscribed; a cycle runs on head 0's Solution and takes the other heads' Solutions of the same
frame. Without ``--gyro`` the tracker-only filter uses the first valid head; with it the MEKF is
updated by every valid head, each with its own mount and covariance.

Start-up: INIT + PING every wheel (and read its rotor inertia), boot the tracker, set its
mounting (so its Solution is q_i2b, read as ``v_body = A(q) v_icrf``), subscribe to the
Solution (or poll it with ``"poll": true``), then command every wheel to zero torque: in
lockstep that write completes the emulator's first step.

Each cycle, on a Solution frame: read every wheel's speed, propagate and correct the attitude
filter, run the controller (slew to ``target_xyzw``, or detumble then hold where it stopped),
and send a WRITE FILE torque to every wheel; the write to the last wheel is the cycle's last
transmission, the emulator's lockstep "done" signal (see ``firmware_bridge.closed_loop``).
The cyclic torque commands go out with Poll = 0, as C2A's wheel driver sends them: the wheel
executes them without a reply, so a cycle costs one round trip per wheel (the speed read), not
two, and the commands of one bus leave in one write (``"acknowledged_writes": true`` sends them
one by one and waits for every ACK instead). Start-up and recovery commands are always
acknowledged.
One line per second goes to stderr.

With ``--gyro PORT`` (a STIM210) it first sends the gyro's flight start-up commands, and each
cycle feeds the gyro's datagrams and the Solution to the gyro-stellar MEKF
(``gyro_stellar.GyroStellar``; ``"gyro"`` in the config: the datasheet noise, the mount, the
Solution's age against the gyro sample). Once the MEKF runs (the first valid Solution after the
gyro's start-up), the controller takes its attitude from it; until then, and whenever the gyro
stops, it flies on the tracker-only filter as without ``--gyro``.

The controller's rate on the MEKF (``"control_rate": "model"``) is the MEKF attitude's rate
through the dynamics model: ``rate_filter``, an alpha-beta filter fed the MEKF's attitude every
cycle and propagated with the torque commanded (Euler's equation, the configured inertia), as a
real ADCS's rate estimate combines its gyro, its tracker and its torque model. The raw gyro
sample - bias (``"gyro"``) carries the gyro's white rate noise (ARW 0.1 deg/sqrt(h): 19"/s per
10 Hz sample); the rate loop makes the body follow it, so the pointing random-walks by the
gyro's angle random walk, held only by the attitude gain (variance ARW^2 / (2 k_att) per axis:
8" at k_att 0.3), while the MEKF's knowledge is 2-3" (``bench/hold_jitter.py``,
``bench/control_loop_model.py``; ``high-rate``'s hold went from 19.6" to 5.7" rms).

``"schedule"``: target changes (the scenario's ``attitude_command`` events), a list of
``{"unix_us", "target_xyzw", "mode"}`` (targets are scalar-last Hamilton ``body_from_icrf``, as
in the scenario file); a change applies from the first Solution whose time
stamp is at or after ``unix_us`` (tracker time, so every run switches at the same frame).

Power cycles: after ``recover_after_s`` without a Solution the flight computer asks the tracker
for its Version telemetry; a tracker back in its bootloader (program 1) is booted, given its
mounting and subscribed again, and every wheel is commanded to zero torque (in lockstep that
write completes the emulator's step, as at start-up).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from .attitude_filter import AttitudeFilter, matrix_from_xyzw, xyzw_from_matrix
from .controller import AttitudeController, ControllerGains
from .drivers import NspBus, NspWheel, SagittaClient, WheelError, open_port
from .gyro_stellar import GyroStellar
from .stim210_client import BAUD as STIM210_BAUD
from .stim210_client import Stim210Client

__all__ = ["DEFAULT_CONFIG", "main", "run"]

DEFAULT_CONFIG: dict = {
    "inertia_kg_m2": [[12.0, 0.3, -0.2], [0.3, 10.0, 0.15], [-0.2, 0.15, 8.0]],
    "wheel_axes_body": None,
    "wheel_addresses": [0x20, 0x21, 0x22, 0x23],
    "wheel_profile": "rw4-12",
    "wheel_inertia_kg_m2": 1.2e-3,
    "wheel_max_torque_nm": 0.02,
    "body_from_sensor_xyzw": [1.0, 0.0, 0.0, 0.0],
    "target_xyzw": None,
    "mode": "hold",
    "poll": False,
    "gains": {},
    "filter": {},
    "solution_timeout_s": 10.0,
    "wheel_timeout_s": 1.0,  # wall-clock wait for a wheel's reply (a lockstep session raises it)
    "tracker_baud": 115200,
    "wheel_baud": 115200,
    "detumble_rate_rad_s": math.radians(0.02),
    "schedule": [],         # [{"unix_us": int, "target_xyzw": [x, y, z, w], "mode": "slew"}, ...]
    "recover_after_s": 1.0,  # silence before checking whether the tracker was power-cycled
    "attitude_log": None,  # path: one line per decoded solution "unix_us valid qx qy qz qw"
    "estimate_log": None,  # path: one line per cycle "unix_us estimator heads_valid qx qy qz qw" (body_from_icrf)
    "acknowledged_writes": False,  # cyclic torque commands with Poll = 1 (wait for each ACK)
    # with the gyro, the rate the controller flies on: "model" (the MEKF attitude's rate through the
    # dynamics model: ``rate_filter``, an alpha-beta filter on the MEKF's attitude, propagated with
    # the commanded torque) or "gyro" (the last gyro sample - bias, which puts the gyro's angle
    # random walk into the pointing: see the module docstring)
    "control_rate": "model",
    "rate_filter": {"alpha": 0.2, "beta": 0.02},
    "gyro": {},  # with --gyro: the STIM210's datasheet noise, mount, Solution age (gyro_stellar.GYRO_DEFAULTS)
    # several heads (one --tracker each, in this order): [{"name", "body_from_sensor_xyzw",
    # optional "cross_boresight_sigma_arcsec", "roll_sigma_arcsec"}]; empty: one head on
    # body_from_sensor_xyzw
    "heads": [],
    "head_wait_s": 0.5,  # wall-clock wait for another head's Solution of the same frame
}


def _pyramid_axes(n: int) -> list[list[float]]:
    el = math.atan(1 / math.sqrt(2))
    return [[math.cos(el) * math.cos(math.radians(45 + 90 * k)), math.cos(el) * math.sin(math.radians(45 + 90 * k)),
             math.sin(el)] for k in range(n)]


def _say(msg: str) -> None:
    print(f"obc: {msg}", file=sys.stderr, flush=True)


def head_configs(cfg: dict, n: int) -> list[dict]:
    """The ``n`` heads' configuration (name, mount, noise), head 0 first; one head without ``"heads"``."""
    heads = list(cfg.get("heads") or [])
    if not heads:
        heads = [{"name": "tracker", "body_from_sensor_xyzw": cfg["body_from_sensor_xyzw"]}]
    if len(heads) != n:
        raise SystemExit(f"obc: {n} tracker port(s) for {len(heads)} head(s) in the configuration's \"heads\"")
    for k, head in enumerate(heads):
        q = head.get("body_from_sensor_xyzw")
        if not isinstance(q, list | tuple) or len(q) != 4 or abs(math.sqrt(sum(v * v for v in q)) - 1) > 1e-6:
            raise SystemExit(f"obc: heads[{k}].body_from_sensor_xyzw must be a unit quaternion [x, y, z, w], got {q!r}")
    return heads


class FlightComputer:
    """The reference flight computer; ``tracker`` is head 0, ``more_heads`` the other heads' drivers
    (``cfg["heads"]`` gives every head's name and mount, head 0 first)."""

    def __init__(self, tracker: SagittaClient, wheels: list[NspWheel], cfg: dict,
                 gyro: Stim210Client | None = None, more_heads: list[SagittaClient] | None = None) -> None:
        self.tracker = tracker
        self.more_heads = list(more_heads or [])
        self.heads = head_configs(cfg, 1 + len(self.more_heads))
        self.head_updates = [0] * len(self.heads)  # valid Solutions used, per head
        # with a gyro: the MEKF steers once it runs; the tracker-only filter is the fall-back until then
        self.gyro = None if gyro is None else GyroStellar(gyro, self.heads[0]["body_from_sensor_xyzw"],
                                                          cfg.get("gyro"), heads=self.heads)
        self.wheels = wheels
        self.cfg = cfg
        axes = cfg["wheel_axes_body"] or _pyramid_axes(len(wheels))
        self.ctl = AttitudeController(cfg["inertia_kg_m2"], axes, cfg["wheel_inertia_kg_m2"],
                                      cfg["wheel_max_torque_nm"], ControllerGains(**cfg["gains"]))
        self.filter = AttitudeFilter(cfg["inertia_kg_m2"], **cfg["filter"])
        if cfg["control_rate"] not in ("model", "gyro"):
            raise SystemExit(f"obc: control_rate must be \"model\" or \"gyro\", got {cfg['control_rate']!r}")
        self.rate_filter = AttitudeFilter(cfg["inertia_kg_m2"], **cfg["rate_filter"])
        self.target = None if cfg["target_xyzw"] is None else matrix_from_xyzw(cfg["target_xyzw"])
        self.mode = cfg["mode"]
        self.torque = np.zeros(3)
        self.control_rate = np.zeros(3)  # the rate the controller took last cycle (body axes, rad/s)
        self.cycles = 0
        self._last_print = 0.0
        self._log = open(cfg["attitude_log"], "a", buffering=1) if cfg.get("attitude_log") else None  # noqa: SIM115
        self._est_log = open(cfg["estimate_log"], "a", buffering=1) if cfg.get("estimate_log") else None  # noqa: SIM115
        self.schedule = sorted(cfg.get("schedule") or [], key=lambda e: e["unix_us"])

    def _apply_schedule(self, unix_us: int) -> None:
        while self.schedule and unix_us >= self.schedule[0]["unix_us"]:
            entry = self.schedule.pop(0)
            self.target = matrix_from_xyzw(entry["target_xyzw"])
            self.mode = entry.get("mode", "slew")
            if self.mode == "detumble":
                self.target = None
            _say(f"new target at tracker time {entry['unix_us']} us: {entry['target_xyzw']} ({self.mode})")

    def start(self) -> None:
        if self.gyro is not None:
            self.gyro.configure()
        for w in self.wheels:
            w.init()
            _say(f"wheel 0x{w.address:02X}: {w.ping()}")
        if self.wheels and self.cfg["wheel_profile"] == "rw4-12":
            # the wheel reports its rotor inertia (file 0x28): control with what the wheel says
            inertia = [w.inertia() for w in self.wheels]
            if not np.allclose(inertia, self.ctl.wheel_inertia, rtol=1e-6):
                _say(f"wheels report rotor inertia {inertia} kg m^2 (configured {self.cfg['wheel_inertia_kg_m2']})")
                self.ctl.wheel_inertia = np.asarray(inertia, dtype=float)
        self.start_tracker()
        for w in self.wheels:
            w.command("torque", 0.0)
        _say("ready")

    def start_tracker(self, heads: list[int] | None = None) -> None:
        """Boot each head (``heads``: their indices, default all), set its mounting, subscribe."""
        clients = [self.tracker, *self.more_heads]
        for k in range(len(clients)) if heads is None else heads:
            client, name = clients[k], self.heads[k]["name"]
            if not client.boot():
                _say(f"{name} boot: no OK reply (already running?)")
            if not client.set_mounting(self.heads[k]["body_from_sensor_xyzw"]):
                _say(f"{name} refused the mounting parameter")
            if not self.cfg["poll"] and not client.subscribe(24):
                _say(f"{name} refused the subscription")

    def other_solutions(self, unix_us: int) -> list:
        """The other heads' Solutions of head 0's frame (``unix_us``): one per head, None if none came
        within ``head_wait_s`` (older ones still queued are skipped: the heads share a frame clock)."""
        out = []
        for client in self.more_heads:
            found = None
            deadline = time.monotonic() + self.cfg["head_wait_s"]
            while found is None:
                got = (client.request_solution(self.cfg["head_wait_s"]) if self.cfg["poll"]
                       else client.next_solution(max(deadline - time.monotonic(), 0.0)))
                if got is None:
                    break
                if got[1] >= unix_us:
                    found = got if got[1] == unix_us else None
                    break
            out.append(None if found is None else found[0])
        return out

    def recover(self) -> bool:
        """After a silence: re-start a tracker that is back in its bootloader; True if it was."""
        program = self.tracker.version_program()
        if program != 1:
            return False
        _say("tracker is in its bootloader (power cycle?): booting it again")
        self.start_tracker([0])
        self.filter = AttitudeFilter(self.cfg["inertia_kg_m2"], **self.cfg["filter"])
        self.torque = np.zeros(3)
        for w in self.wheels:
            w.command("torque", 0.0)
        return True

    def cycle(self, solution, unix_us: int, speeds: list[float], others: list | None = None) -> None:
        """One control cycle on head 0's ``solution`` and the other heads' (``others``, None: none came).

        Without the gyro the tracker-only filter takes the first valid head's Solution; with it
        the MEKF takes every valid head's, each with its own mount and covariance."""
        t_s = unix_us * 1e-6
        solutions = [solution, *(others or [])]
        valid = [k for k, s in enumerate(solutions) if s is not None and s.valid]
        for k in valid:
            self.head_updates[k] += 1
        self._apply_schedule(unix_us)
        if self._log is not None:
            # scalar-last quaternion of the decoded body_from_icrf (Hamilton, v_body = R v_icrf)
            q = " ".join(f"{v:.9f}" for v in xyzw_from_matrix(solution.body_from_icrf))
            self._log.write(f"{unix_us} {int(solution.valid)} {q}\n")
        h = self.ctl.wheel_momentum_body(speeds)
        self.filter.propagate(t_s, self.torque, h)
        if valid:  # the first valid head (all are in body axes: each has its mounting)
            self.filter.update(t_s, solutions[valid[0]].body_from_icrf)
        if self.gyro is not None:
            self.gyro.cycle(xyzw_from_matrix(solution.body_from_icrf), bool(solution.valid), t_s,
                            [None if s is None else (xyzw_from_matrix(s.body_from_icrf), bool(s.valid))
                             for s in solutions[1:]])
        est = self.gyro if self.gyro is not None and self.gyro.ready else self.filter
        if est is self.filter and (self.filter.body_from_icrf is None or not self.filter.locked):
            u = np.zeros(len(self.wheels))  # nothing to control on: hold the wheels
        else:
            attitude, rate = est.body_from_icrf, est.rate
            if est is self.gyro:
                rate = self._control_rate(t_s, attitude, rate, h)
            else:
                self.rate_filter.body_from_icrf = None  # starts again on the MEKF's attitude when it flies
            target = self.target
            if self.mode == "detumble":
                if np.linalg.norm(rate) < self.cfg["detumble_rate_rad_s"] and self.filter.measurements > 20:
                    self.mode = "hold"
                    self.target = attitude.copy()
                    _say(f"detumbled; holding {np.round(xyzw_from_matrix(self.target), 5).tolist()}")
                target = None if self.mode == "detumble" else self.target
            elif target is None:
                self.target = target = attitude.copy()
            self.control_rate = rate
            tau = self.ctl.body_torque(attitude, rate, speeds, target)
            u = self.ctl.wheel_torques(tau, speeds)
            if self._est_log is not None:
                q = " ".join(f"{v:.9f}" for v in xyzw_from_matrix(attitude))
                self._est_log.write(f"{unix_us} {'mekf' if est is self.gyro else 'filter'} {len(valid)} {q}\n")
        self.torque = -self.ctl.axes @ u
        if self.cfg["acknowledged_writes"]:
            for w, value in zip(self.wheels, u, strict=True):
                w.command("torque", float(value))
        else:  # one burst per bus, in wheel order (the last wheel's write still comes last)
            bursts: dict[int, tuple[NspBus, list[bytes]]] = {}
            for w, value in zip(self.wheels, u, strict=True):
                bursts.setdefault(id(w.bus), (w.bus, []))[1].append(w.command_frame("torque", float(value)))
            for bus, frames in bursts.values():
                bus.send(frames)
        self.cycles += 1
        now = time.monotonic()
        if now - self._last_print >= 1.0:
            self._last_print = now
            rate = np.degrees(np.linalg.norm(est.rate if est is not self.filter else self.filter.rate))
            gyro = "" if self.gyro is None else (f" gyro={'mekf' if est is self.gyro else 'off'} samples="
                                                 f"{self.gyro.samples} rejected={self.gyro.rejected}")
            heads = "" if not self.more_heads else f" heads_valid={len(valid)}/{len(solutions)}"
            _say(f"cycle {self.cycles} t={t_s:.1f} valid={int(solution.valid)}{heads} mode={self.mode} "
                 f"rate={rate:.4f} deg/s |h|={self.ctl.stored_momentum(speeds):.4f} N m s{gyro}")

    def _control_rate(self, t_s: float, attitude: np.ndarray, gyro_rate: np.ndarray, h: np.ndarray) -> np.ndarray:
        """The rate the controller takes on the MEKF: the MEKF attitude's rate through the dynamics
        model (``rate_filter`` follows the MEKF's attitude every cycle, propagated with the torque
        commanded last cycle), or the gyro's (``control_rate = "gyro"``). The filter starts on the
        tracker-only filter's rate, which flew until now (the gyro's rate then still has the whole
        bias in it: the MEKF has only started to estimate it), or on the gyro's without one."""
        rf = self.rate_filter
        if rf.body_from_icrf is None:
            rf.update(t_s, attitude)
            rf.rate = np.array(self.filter.rate if self.filter.locked else gyro_rate, dtype=float)
        else:
            rf.propagate(t_s, self.torque, h)
            rf.update(t_s, attitude)
        return rf.rate.copy() if self.cfg["control_rate"] == "model" else gyro_rate

    def run(self, max_cycles: int | None = None) -> int:
        timeout = self.cfg["solution_timeout_s"]
        recover = min(float(self.cfg.get("recover_after_s") or timeout), timeout)
        while max_cycles is None or self.cycles < max_cycles:
            got, waited = None, 0.0
            while got is None and waited < timeout:
                got = (self.tracker.request_solution(recover) if self.cfg["poll"]
                       else self.tracker.next_solution(recover))
                waited += recover
                if got is None and waited < timeout and self.recover():
                    waited = 0.0
            if got is None:
                _say(f"no solution from the tracker for {timeout} s; stopping")
                return 0
            solution, unix_us, _ = got
            others = self.other_solutions(unix_us)
            speeds = [w.speed() for w in self.wheels]
            self.cycle(solution, unix_us, speeds, others)
        return 0


def run(tracker_url: str | list[str], wheel_urls: list[str], cfg: dict, gyro_url: str | None = None) -> int:
    """Fly on the tracker port(s) (head 0 first), the wheel ports and optionally the gyro port."""
    tracker_urls = [tracker_url] if isinstance(tracker_url, str) else list(tracker_url)
    head_configs(cfg, len(tracker_urls))
    tport = open_port(tracker_urls[0], cfg["tracker_baud"])
    hports = [open_port(url, cfg["tracker_baud"]) for url in tracker_urls[1:]]
    gport = open_port(gyro_url, STIM210_BAUD) if gyro_url else None
    ports = {url: open_port(url, cfg["wheel_baud"]) for url in dict.fromkeys(wheel_urls)}
    buses = {url: NspBus(p) for url, p in ports.items()}
    addresses = cfg["wheel_addresses"]
    if len(wheel_urls) == 1:
        wheel_urls = wheel_urls * len(addresses)
    if len(wheel_urls) != len(addresses):
        raise SystemExit(f"obc: {len(wheel_urls)} wheel ports for {len(addresses)} wheel addresses")
    wheels = [NspWheel(buses[u], a, cfg["wheel_profile"], cfg["wheel_timeout_s"])
              for u, a in zip(wheel_urls, addresses, strict=True)]
    fc = FlightComputer(SagittaClient(tport), wheels, cfg, None if gport is None else Stim210Client(gport),
                        [SagittaClient(p) for p in hports])
    try:
        fc.start()
        return fc.run()
    except WheelError as exc:
        _say(str(exc))
        return 1
    finally:
        tport.close()
        for p in hports:
            p.close()
        if gport is not None:
            gport.close()
        for p in ports.values():
            p.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m firmware_bridge.reference_obc",
                                description="Reference flight computer: star tracker + NSP reaction wheels.")
    p.add_argument("--tracker", required=True, action="append",
                   help="tracker port (device path or pyserial URL); once per head, head 0 first")
    p.add_argument("--wheels", action="append", default=[], help="wheel port; once (multi-drop) or per wheel")
    p.add_argument("--gyro", default=None, help="STIM210 gyro port: fly on the gyro-stellar MEKF")
    p.add_argument("--config", default="{}", help="JSON object overriding DEFAULT_CONFIG (or @file.json)")
    args = p.parse_args(argv)
    text = args.config
    if text.startswith("@"):
        with open(text[1:], encoding="utf-8") as fobj:
            text = fobj.read()
    cfg = {**DEFAULT_CONFIG, **json.loads(text)}
    if not args.wheels:
        p.error("at least one --wheels port is needed")
    try:
        return run(args.tracker, args.wheels, cfg, args.gyro)
    except KeyboardInterrupt:
        return 130
