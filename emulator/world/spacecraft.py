"""The spacecraft the emulator flies: MuJoCo bus + wheels, analytic orbit and environment.

Time: ``step_to(t_ns)`` advances MuJoCo in steps of ``timestep_ns`` counted from the current
``t_ns``; if ``t_ns`` is not on that grid the last step is shortened so that the state lands
exactly on ``t_ns`` (the next call starts a new grid there). Wheel motor torques, Coulomb
friction and disturbance torques are evaluated at the start of each step and held over it
(zero-order hold); viscous friction is integrated by MuJoCo.

MuJoCo's scalar-first quaternions never leave this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from emulator.frames import matrix_from_xyzw, wxyz_from_xyzw, xyzw_from_wxyz
from emulator.world import disturbances as dist
from emulator.world.config import OrbitConfig, SpacecraftConfig, parse_utc
from emulator.world.environment import (
    EARTH_RADIUS_M,
    SUN_RADIUS_M,
    Environment,
    environment_at,
    kepler_environment_at,
    sunlit_fraction,
)
from emulator.world.environment_kernel import DDOT_ADDRESS
from emulator.world.ephemeris import sun_position_icrf_m
from emulator.world.geometry_kernel import DGEMV_ADDRESS, sensor_geometry
from emulator.world.mjcf import BUS_BODY, OCCLUDER_GROUP, build_mjcf, sensor_site, wheel_actuator, wheel_joint
from emulator.world.orbit import KeplerPropagator, make_propagator
from emulator.world.ray_kernel import RAY_ADDRESSES, cast
from emulator.world.step_kernel import MJ_STEP_ADDRESS, substeps
from emulator.world.substep_kernel import MODE_CODES, substep_inputs
from emulator.world.timescale import check_in_range
from emulator.world.wheels import WheelBank, WheelControllerState, WheelMode, limit_motor_torque

__all__ = ["Spacecraft", "SpacecraftState"]


@dataclass(frozen=True)
class SpacecraftState:
    """Everything needed to continue a run bit for bit (see ``Spacecraft.restore``)."""

    t_ns: int
    mujoco_state: bytes
    controllers: tuple[WheelControllerState, ...]
    motor_torques_nm: tuple[float, ...]
    friction_torques_nm: tuple[float, ...]
    clipped_nm: tuple[float, ...]


def _mat_from_wxyz(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class Spacecraft:
    """A spacecraft in orbit; see the module docstring for the time-stepping rules."""

    def __init__(
        self,
        config: SpacecraftConfig,
        orbit: OrbitConfig | None = None,
        epoch_utc: str = "2026-01-01T00:00:00Z",
        mjcf_path: str | None = None,
    ):
        self.config = config
        self.epoch = parse_utc(epoch_utc, "epoch_utc")
        self._epoch_unix_s = self.epoch.timestamp()
        check_in_range(self._epoch_unix_s, "epoch_utc")
        self.orbit = orbit if orbit is not None else OrbitConfig.circular()
        self._propagator = make_propagator(self.orbit, self.epoch)
        if mjcf_path is None:
            self.model = mujoco.MjModel.from_xml_string(build_mjcf(config))
        else:
            self.model = mujoco.MjModel.from_xml_path(str(mjcf_path))
            self.model.opt.timestep = config.timestep_s
        self.data = mujoco.MjData(self.model)
        self._qpos, self._qvel = self.data.qpos, self.data.qvel  # (views of its buffers, held)
        self._scratch = mujoco.MjData(self.model)
        self._opt = self.model.opt  # (its options, held: each attribute access builds a wrapper)
        self._integrating = False  # a wheel in speed or momentum mode when last packed (_pack_wheels)
        self._wheel_par: tuple | None = None  # (wheel bank, its parameter rows): _pack_wheels
        self._ray_data: mujoco.MjData | None = None  # the ray casts' own (``_cast``)
        self._rays_rigid = False
        self._bind_names()
        # the model's arrays read per frame, held (each attribute access builds a new view)
        self._site_quat, self._site_pos, self._ngeom = self.model.site_quat, self.model.site_pos, self.model.ngeom
        self._dt_ns = config.timestep_ns
        self.t_ns = 0
        self.wheel_bank = WheelBank(config.wheels)
        n = len(config.wheels)
        self._motor = np.zeros(n)
        self._friction = np.zeros(n)
        self._clipped = np.zeros(n)
        self._set_initial_state()
        self._inertia_body = self._composite_inertia_body()
        self._inertia_rows = tuple(tuple(row) for row in self._inertia_body.tolist())
        # gravity gradient alone on a Kepler orbit (the shipped scenarios): a float fast path
        self._gg_fast = (config.gravity_gradient and not (config.srp or config.aero)
                         and config.magnetic_dipole_am2 is None and hasattr(self._propagator, "position_xyz"))
        self._state_size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION)
        # the arrays every substep writes, looked up once (each attribute access builds a view);
        # the compiled torque writes the bus's row of xfrc_applied in place
        d = self.data
        self._gg_args = (d.xfrc_applied[self._bus, 3:6], d.qpos, self._qpos_bus + 3,
                         np.ascontiguousarray(self._inertia_body, dtype=float))
        # the compiled substep (substep_kernel.py): the Kepler orbit's constants when the
        # gravity gradient alone is on (else empty: the Python disturbances follow the kernel)
        orbit = None  # a Kepler orbit's constants (substep_kernel.kepler_position's layout)
        if isinstance(self._propagator, KeplerPropagator):
            p = self._propagator
            orbit = np.array([p._m0, p._n, p.epoch_unix_s, p.orbit.e, p.orbit.a_m, *p._p_xyz, *p._q_xyz])
        kep = orbit if self._gg_fast and orbit is not None else np.zeros(0)
        self._gg_fast = self._gg_fast and kep.size > 0
        # the environment's Kepler orbit in the same compiled call (environment.kepler_environment_at)
        self._env_kep = orbit if DDOT_ADDRESS is not None else None
        self._substep_args = (d.qvel, d.ctrl, d.qfrc_applied, self._wheel_dof.astype(np.int64),
                              self._wheel_act.astype(np.int64))
        self._gg_kernel_args = (self._gg_args[0], d.qpos, int(self._qpos_bus + 3), self._gg_args[3], kep)
        self._apply_inputs(self.config.timestep_s, dry=True)  # load the compiled kernel now, not in the first frame
        # the compiled substep loop (step_kernel.py) for the compiled gravity gradient's path
        self._compiled_steps = self._gg_fast and MJ_STEP_ADDRESS is not None
        self._model_address, self._data_address = self.model._address, self.data._address
        self._no_constraints()
        if self._compiled_steps:  # load it now, not in the first frame: zero substeps
            substeps(MJ_STEP_ADDRESS, self._model_address, self._data_address, 0, *self._substep_args,
                     *self._pack_wheels(), self._motor, self._friction, config.timestep_s, *self._gg_kernel_args,
                     self._epoch_unix_s, 0, self._dt_ns, dist.EARTH_MU_M3_S2)

    # ----------------------------------------------------------------- setup
    def _no_constraints(self) -> None:
        """Skip MuJoCo's constraint stage (``mjDSBL_CONSTRAINT``, ~1 us of a ~18 us step) when the
        model can have no constraint at all: contacts disabled, no equality, no joint or tendon
        limits, no friction loss (the built spacecraft's model). With no constraint rows the stage
        computes nothing: the same bits (tests/emulator/world/test_step_kernel.py)."""
        m = self.model
        flags = m.opt.disableflags
        if (flags & mujoco.mjtDisableBit.mjDSBL_CONTACT and m.neq == 0 and m.nflex == 0 and not m.jnt_limited.any()
                and not m.tendon_limited.any() and not m.dof_frictionloss.any()
                and not m.tendon_frictionloss.any()):
            m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT

    def _bind_names(self) -> None:
        m = self.model
        self._bus = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BUS_BODY)
        if (
            self._bus < 0
            or m.body_jntnum[self._bus] != 1
            or m.jnt_type[m.body_jntadr[self._bus]] != mujoco.mjtJoint.mjJNT_FREE
        ):
            raise ValueError(f"MJCF must have a body {BUS_BODY!r} with one free joint")
        jnt = m.body_jntadr[self._bus]
        self._qpos_bus, self._qvel_bus = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
        self._wheel_dof, self._wheel_act = [], []
        for i in range(len(self.config.wheels)):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, wheel_joint(i))
            a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, wheel_actuator(i))
            if j < 0 or a < 0 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(
                    f"MJCF must have hinge joint {wheel_joint(i)!r} and motor {wheel_actuator(i)!r} "
                    f"(config.wheels has {len(self.config.wheels)})"
                )
            self._wheel_dof.append(int(m.jnt_dofadr[j]))
            self._wheel_act.append(a)
        self._wheel_dof = np.array(self._wheel_dof, dtype=int)
        self._wheel_act = np.array(self._wheel_act, dtype=int)
        self._sites = {}
        self._mounts: dict[int, tuple] = {}
        self._inv_mounts: dict[int, tuple] = {}
        self._ray_mounts: dict[int, tuple] = {}  # site -> (sensor_from_body_xyzw it was made of, body_from_sensor.T)
        for s in self.config.sensors:
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, sensor_site(s.name))
            if sid < 0 or m.site_bodyid[sid] != self._bus:
                raise ValueError(
                    f"MJCF must have a site {sensor_site(s.name)!r} on body {BUS_BODY!r} for sensor {s.name!r}"
                )
            self._sites[s.name] = sid

    def _set_initial_state(self) -> None:
        c, d = self.config, self.data
        body_from_icrf = Rotation.from_quat(c.initial_body_from_icrf_xyzw)
        d.qpos[self._qpos_bus : self._qpos_bus + 3] = 0.0
        d.qpos[self._qpos_bus + 3 : self._qpos_bus + 7] = wxyz_from_xyzw(body_from_icrf.inv().as_quat())
        d.qvel[self._qvel_bus : self._qvel_bus + 3] = 0.0
        d.qvel[self._qvel_bus + 3 : self._qvel_bus + 6] = c.initial_rate_body_rad_s
        if c.initial_wheel_speeds_rad_s is not None:
            d.qvel[self._wheel_dof] = c.initial_wheel_speeds_rad_s
        mujoco.mj_forward(self.model, d)

    def _composite_inertia_body(self) -> np.ndarray:
        """Inertia (kg m^2) of bus + rotors about the system CoM, bus axes (rotors axisymmetric)."""
        m, s = self.model, self._scratch
        mujoco.mj_resetData(m, s)
        s.qpos[self._qpos_bus + 3 : self._qpos_bus + 7] = (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_kinematics(m, s)
        mujoco.mj_comPos(m, s)
        bodies = [b for b in range(m.nbody) if b == self._bus or _is_descendant(m, b, self._bus)]
        masses = m.body_mass[bodies]
        com = (masses[:, None] * s.xipos[bodies]).sum(axis=0) / masses.sum()
        total = np.zeros((3, 3))
        for b, mass in zip(bodies, masses, strict=True):
            rot = s.ximat[b].reshape(3, 3)
            r = s.xipos[b] - com
            total += rot @ np.diag(m.body_inertia[b]) @ rot.T + mass * (r @ r * np.eye(3) - np.outer(r, r))
        return total

    # --------------------------------------------------------------- stepping
    def step_to(self, t_ns: int) -> None:
        """Advance to ``t_ns`` (integer ns since the epoch); see the module docstring."""
        t_ns = int(t_ns)
        if t_ns < self.t_ns:
            raise ValueError(f"t_ns must be >= the current time {self.t_ns} ns (no stepping back), got {t_ns}")
        if t_ns == self.t_ns:
            return
        m, d = self.model, self.data
        opt = self._opt
        nominal = opt.timestep
        step, dt_nominal = mujoco.mj_step, self._dt_ns
        # the substep's inputs in one compiled call (substep_kernel.py); the controllers' state
        # is packed for it here and their integrators written back when the steps end
        par, state = self._pack_wheels()
        qvel, ctrl, qfrc, dof, act = self._substep_args
        gg_out, qpos, q0, inertia, kep = self._gg_kernel_args
        motor, friction, mu, epoch = self._motor, self._friction, dist.EARTH_MU_M3_S2, self._epoch_unix_s
        python_torque = not self._gg_fast
        t = self.t_ns  # a local, written back after every step (the Python torque path reads the attribute)
        shortened = False
        try:
            whole = (t_ns - t) // dt_nominal
            if self._compiled_steps and whole:
                # the whole nominal substeps in one compiled call (step_kernel.py: the same
                # substep inputs and the same C mj_step, the same bits)
                t = self.t_ns = substeps(MJ_STEP_ADDRESS, self._model_address, self._data_address, whole,
                                         qvel, ctrl, qfrc, dof, act, par, state, motor, friction, nominal,
                                         gg_out, qpos, q0, inertia, kep, epoch, t, dt_nominal, mu)
            while t < t_ns:
                dt_ns = t_ns - t
                if dt_ns >= dt_nominal:
                    dt_ns, dt_s = dt_nominal, nominal
                else:  # the shortened last step
                    dt_s = opt.timestep = dt_ns * 1e-9
                    shortened = True
                substep_inputs(qvel, ctrl, qfrc, dof, act, par, state, motor, friction, dt_s,
                               gg_out, qpos, q0, inertia, kep, epoch + t * 1e-9, mu)
                if python_torque:
                    self._apply_torque()
                step(m, d)
                t += dt_ns
                self.t_ns = t
        finally:
            if shortened:
                opt.timestep = nominal
            if self._integrating:  # (a speed or momentum loop: the only modes whose integrator moves)
                self._unpack_wheels(state)

    def step(self, n: int = 1) -> None:
        self.step_to(self.t_ns + n * self._dt_ns)

    def _pack_wheels(self) -> tuple[np.ndarray, np.ndarray]:
        """The compiled substep's per-wheel parameters (``substep_kernel.PAR_COLUMNS``; built once
        per wheel bank) and the controllers' state (mode code, set-point, integrator), one row per
        wheel."""
        controllers = self.wheel_bank.controllers
        cached = self._wheel_par
        if cached is None or cached[0] is not self.wheel_bank:
            rows = []
            for c, w in zip(controllers, self.config.wheels, strict=True):
                cw = c.wheel
                rows.append((c.kp, c.ki, cw.max_torque_nm, cw.max_speed_rad_s, cw.inertia_kg_m2,
                             w.viscous_nm_s, w.coulomb_nm, w.inertia_kg_m2))
            cached = self._wheel_par = (self.wheel_bank, np.array(rows, dtype=float).reshape(len(rows), 8))
        codes = MODE_CODES  # keyed by the mode's value (an Enum member's hash is a Python call)
        state = [(codes[c.mode._value_], c.setpoint, c.integrator) for c in controllers]
        self._integrating = any(row[0] >= 2 for row in state)  # speed (2) or momentum (3)
        return cached[1], np.array(state, dtype=float).reshape(len(state), 3)

    def _unpack_wheels(self, state: np.ndarray) -> None:
        for c, integrator in zip(self.wheel_bank.controllers, state[:, 2].tolist(), strict=True):
            c.integrator = integrator

    def _apply_inputs(self, dt_s: float, *, dry: bool = False) -> None:
        """The inputs of one substep of ``dt_s`` at the current state, as :meth:`step_to` applies
        them (``dry``: computed into scratch arrays, nothing of the spacecraft changed)."""
        par, state = self._pack_wheels()
        qvel, ctrl, qfrc, dof, act = self._substep_args
        gg_out, qpos, q0, inertia, kep = self._gg_kernel_args
        motor, friction = self._motor, self._friction
        if dry:
            ctrl, qfrc, gg_out = ctrl.copy(), qfrc.copy(), np.zeros(3)
            motor, friction = motor.copy(), friction.copy()
        substep_inputs(qvel, ctrl, qfrc, dof, act, par, state, motor, friction, dt_s,
                       gg_out, qpos, q0, inertia, kep, self._epoch_unix_s + self.t_ns * 1e-9, dist.EARTH_MU_M3_S2)
        if dry:
            return
        self._unpack_wheels(state)
        if not self._gg_fast:
            self._apply_torque()

    def _apply_torque(self) -> None:
        """The disturbance torques of the Python path (any other than the gravity gradient alone on a
        Kepler orbit), held over the substep."""
        d = self.data
        torque = self._disturbance_torque_body()
        if torque is not None:
            rot = _mat_from_wxyz(d.qpos[self._qpos_bus + 3 : self._qpos_bus + 7])
            d.xfrc_applied[self._bus, 3:6] = rot @ torque

    def _disturbance_torque_body(self) -> np.ndarray | None:
        c = self.config
        if not (c.gravity_gradient or c.srp or c.aero or c.magnetic_dipole_am2 is not None):
            return None
        unix_s = self._epoch_unix_s + self.t_ns * 1e-9
        pos, vel = self._propagator.state(unix_s)
        q = self.data.qpos[self._qpos_bus + 3 : self._qpos_bus + 7]
        body_from_icrf = _mat_from_wxyz(q).T
        r_body = body_from_icrf @ pos
        torque = np.zeros(3)
        if c.gravity_gradient:
            torque += dist.gravity_gradient_torque_body(r_body, self._inertia_body)
        if c.magnetic_dipole_am2 is not None:
            b_body = body_from_icrf @ dist.dipole_field_icrf_t(pos, unix_s)
            torque += dist.magnetic_torque_body(np.asarray(c.magnetic_dipole_am2), b_body)
        if c.srp:
            sun_rel = sun_position_icrf_m(unix_s) - pos
            sun_d = float(np.linalg.norm(sun_rel))
            earth_d = float(np.linalg.norm(pos))
            sep = math.acos(max(-1.0, min(1.0, float(sun_rel @ -pos) / (sun_d * earth_d))))
            frac = sunlit_fraction(math.asin(SUN_RADIUS_M / sun_d), math.asin(min(1.0, EARTH_RADIUS_M / earth_d)), sep)
            torque += dist.srp_torque_body(
                body_from_icrf @ sun_rel,
                frac,
                c.surface_area_m2,
                c.reflectivity,
                np.asarray(c.centre_of_pressure_body_m),
            )
        if c.aero:
            torque += dist.aero_torque_body(
                pos, vel, body_from_icrf, c.surface_area_m2, c.drag_coefficient, np.asarray(c.centre_of_pressure_body_m)
            )
        return torque

    # ---------------------------------------------------------------- commands
    def set_wheel_commands(self, torque_nm: np.ndarray) -> np.ndarray:
        """Command motor torques (TORQUE mode on every wheel). Returns what the torque limit
        clips off (command - limited); the per-step record is ``clipped_torques()``."""
        tau = np.asarray(torque_nm, dtype=float)
        if tau.shape != (len(self.config.wheels),) or not np.all(np.isfinite(tau)):
            raise ValueError(
                f"torque_nm must be {len(self.config.wheels)} finite numbers (one per wheel), got {torque_nm!r}"
            )
        for i, t in enumerate(tau):
            self.wheel_bank.command(i, WheelMode.TORQUE, float(t))
        speeds = self.wheel_speeds()
        limited = np.array(
            [limit_motor_torque(float(t), float(s), w) for t, s, w in zip(tau, speeds, self.config.wheels, strict=True)]
        )
        self._clipped = tau - limited
        return self._clipped.copy()

    def set_wheel_mode(self, index: int, mode: WheelMode | str, setpoint: float = 0.0) -> None:
        """Command one wheel's controller: idle, speed (rad/s), torque (N m), momentum (N m s)."""
        self.wheel_bank.command(index, mode, setpoint)

    # ------------------------------------------------------------------ truth
    def attitude(self) -> Rotation:
        """``body_from_icrf``."""
        q = self.data.qpos[self._qpos_bus + 3 : self._qpos_bus + 7]
        return Rotation.from_quat(xyzw_from_wxyz(q)).inv()

    def body_from_sensor(self, name: str = "tracker") -> Rotation:
        sid = self._site(name)
        q = self.model.site_quat[sid]
        key = (sid, q.tobytes())
        cached = self._mounts.get(sid)
        if cached is None or cached[0] != key:  # the fixed mount, built once (asked every frame)
            cached = self._mounts[sid] = (key, Rotation.from_quat(xyzw_from_wxyz(q)))
        return cached[1]

    def attitude_xyzw(self) -> tuple[float, float, float, float]:
        """``body_from_icrf`` as a scalar-last quaternion of plain floats (the frame loop's hot path:
        no scipy ``Rotation``; :meth:`attitude` is the same rotation)."""
        w, x, y, z = self._qpos[self._qpos_bus + 3: self._qpos_bus + 7].tolist()  # icrf_from_body
        return (-x, -y, -z, w)

    def sensor_from_body_xyzw(self, name: str = "tracker") -> tuple[float, float, float, float]:
        """The inverse of the fixed mount :meth:`body_from_sensor` as a scalar-last quaternion."""
        sid = self._site(name)
        q = self._site_quat[sid]  # (the model's array, held: each attribute access builds a view)
        key = (sid, q.tobytes())
        cached = self._inv_mounts.get(sid)
        if cached is None or cached[0] != key:
            w, x, y, z = (float(c) for c in q)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            cached = self._inv_mounts[sid] = (key, (-x / n, -y / n, -z / n, w / n))
        return cached[1]

    def sensor_geometry(self, sensor_from_body: tuple, mount_matrix: np.ndarray) -> tuple | None:
        """The frame loop's attitudes and rates in one compiled call (``geometry_kernel.py``) for a
        head's mount (:meth:`sensor_from_body_xyzw`) and its C-contiguous float64 matrix:
        ``(m, body_from_icrf, sensor_from_icrf_xyzw, rate_body)`` with ``m`` a (4, 3) array, rows
        0-2 ``matrix_from_xyzw(sensor_from_icrf_xyzw)``, row 3 ``mount_matrix @ rate_body``; the
        same values as :meth:`attitude_xyzw`, ``compose_xyzw``, :meth:`rate_body_tuple` and
        NumPy's matmul. None without NumPy's BLAS (the caller's Python path)."""
        if DGEMV_ADDRESS is None:
            return None
        return sensor_geometry(DGEMV_ADDRESS, self._qpos, self._qpos_bus, self._qvel, self._qvel_bus,
                               sensor_from_body, mount_matrix)

    def sensor_from_icrf(self, name: str = "tracker") -> Rotation:
        return self.body_from_sensor(name).inv() * self.attitude()

    def rate_body_tuple(self) -> tuple[float, float, float]:
        """:meth:`rate_body` as three floats."""
        return tuple(self._qvel[self._qvel_bus + 3 : self._qvel_bus + 6].tolist())

    def wheel_speeds_tuple(self) -> tuple[float, ...]:
        """:meth:`wheel_speeds` as floats."""
        return tuple(self._qvel[self._wheel_dof].tolist())

    def rate_body(self) -> np.ndarray:
        """Bus angular velocity w.r.t. the ICRF, body axes (rad/s)."""
        return self.data.qvel[self._qvel_bus + 3 : self._qvel_bus + 6].copy()

    def wheel_speeds(self) -> np.ndarray:
        """Rotor speeds relative to the bus (rad/s)."""
        return self.data.qvel[self._wheel_dof].copy()

    def wheel_momenta(self) -> np.ndarray:
        """Rotor momenta J * speed relative to the bus (N m s), what a wheel reports as momentum."""
        return np.array([w.inertia_kg_m2 for w in self.config.wheels]) * self.wheel_speeds()

    def wheel_motor_torques(self) -> np.ndarray:
        """Motor torques applied over the last step (after limits), N m."""
        return self._motor.copy()

    def wheel_torques(self) -> np.ndarray:
        """Net torque on each rotor over the last step: motor + Coulomb + viscous (at the step start), N m."""
        visc = np.array([w.viscous_nm_s for w in self.config.wheels])
        return self._motor + self._friction - visc * self.wheel_speeds()

    def wheel_state(self, index: int) -> tuple[float, float, float]:
        """Wheel ``index``'s speed (rad/s), motor torque and net rotor torque (N m) as floats: the
        entries of :meth:`wheel_speeds`, :meth:`wheel_motor_torques` and :meth:`wheel_torques`
        (the same arithmetic), without building their arrays (read at every wheel request)."""
        speed = float(self.data.qvel[self._wheel_dof[index]])
        motor, friction = float(self._motor[index]), float(self._friction[index])
        return speed, motor, motor + friction - self.config.wheels[index].viscous_nm_s * speed

    def clipped_torques(self) -> np.ndarray:
        """What the torque limit clipped from the last ``set_wheel_commands`` (command - limited)."""
        return self._clipped.copy()

    def inertia_body(self) -> np.ndarray:
        """Composite inertia of the spacecraft about its CoM, bus axes (kg m^2)."""
        return self._inertia_body.copy()

    def _sync_scratch(self) -> mujoco.MjData:
        s = self._scratch
        s.qpos[:] = self.data.qpos
        s.qvel[:] = self.data.qvel
        mujoco.mj_forward(self.model, s)
        return s

    def angular_momentum_icrf(self) -> np.ndarray:
        """Total angular momentum about the system CoM, ICRF axes (N m s), from MuJoCo."""
        s = self._sync_scratch()
        mujoco.mj_subtreeVel(self.model, s)
        return s.subtree_angmom[self._bus].copy()

    def kinetic_energy(self) -> float:
        """Total kinetic energy (J) = 1/2 qvel' M qvel."""
        s = self._sync_scratch()
        out = np.zeros(self.model.nv)
        mujoco.mj_mulM(self.model, s, out, s.qvel)
        return 0.5 * float(s.qvel @ out)

    def environment(self) -> Environment:
        unix_s = self._epoch_unix_s + self.t_ns * 1e-9
        check_in_range(unix_s, "epoch_utc + t_ns")
        if self._env_kep is not None:
            return kepler_environment_at(self.t_ns, unix_s, self._env_kep)
        pos, vel = self._propagator.state(unix_s)  # (fresh arrays: kept, not copied)
        return environment_at(self.t_ns, unix_s, pos, vel, copy=False)

    # -------------------------------------------------------------- occlusion
    def _site(self, name: str) -> int:
        if name not in self._sites:
            raise ValueError(f"sensor must be one of {sorted(self._sites)}, got {name!r}")
        return self._sites[name]

    def ray_blocked(self, origin_body_m: np.ndarray, direction_body: np.ndarray) -> bool:
        """True if the ray from a bus-frame point along a bus-frame direction hits an occluder."""
        return bool(self._cast(np.asarray(origin_body_m, float), np.atleast_2d(np.asarray(direction_body, float)))[0])

    def occluded(self, directions_sensor: np.ndarray, sensor: str = "tracker") -> np.ndarray:
        """For (N, 3) directions in the sensor frame: is the line of sight blocked by the spacecraft's own geometry?"""
        return self.ray_distances(directions_sensor, sensor) >= 0.0

    def ray_distances(self, directions_sensor: np.ndarray, sensor: str = "tracker") -> np.ndarray:
        """:meth:`occluded`'s ray casts: the distance (m) to the first occluder along each of the (N, 3)
        sensor-frame directions, -1 where nothing is hit (``occluded`` is ``>= 0``)."""
        return self.ray_distances_none(directions_sensor, sensor)[0]

    def ray_distances_none(self, directions_sensor: np.ndarray, sensor: str = "tracker") -> tuple[np.ndarray, bool]:
        """:meth:`ray_distances` and whether no ray hit (``distances.max() < 0.0``: a NaN counts
        as a hit; True for no rays), as the compiled casts find it without a NumPy reduction."""
        sid = self._site(sensor)
        dirs = directions_sensor
        if type(dirs) is not np.ndarray or dirs.dtype != _F8 or dirs.ndim != 2:  # (an (N, 3) float array as is)
            dirs = np.atleast_2d(np.asarray(directions_sensor, float))
        if dirs.ndim != 2 or dirs.shape[1] != 3:
            raise ValueError(f"directions must be an (N, 3) finite array, got shape {dirs.shape}")
        x, y, z, w = q = self.sensor_from_body_xyzw(sensor)
        cached = self._ray_mounts.get(sid)
        if cached is None or cached[0] is not q:  # the fixed mount's matrix, built once per mount
            # (a matrix product: Rotation.apply costs ~60 us)
            cached = self._ray_mounts[sid] = (q, matrix_from_xyzw((-x, -y, -z, w)).T)
        origin = self._site_pos[sid]  # the site's position as the model holds it (mj_multiRay only reads it)
        if (RAY_ADDRESSES is not None and self._rays_rigid and self._ngeom and len(dirs)
                and dirs.dtype == _F8 and dirs.flags.c_contiguous):
            # the product and the casts in one compiled call (ray_kernel.py: the same bits and hits)
            dist, none, finite = cast(RAY_ADDRESSES, self._model_address, self._ray_data_address, dirs,
                                      cached[1].T, origin, _OCCLUDER_MASK)
            if finite:
                return dist, none
        dist = self._cast(origin, dirs @ cached[1], distances=True)
        return dist, not len(dist) or bool(dist.max() < 0.0)

    def _cast(self, origin_body: np.ndarray, dirs_body: np.ndarray, distances: bool = False) -> np.ndarray:
        """Ray casts in the bus frame (the ray data places the bus at the identity pose): hit or not
        per ray (``distances``: the distance to the hit, -1 for none)."""
        m = self.model
        # a finite sum means every entry is finite (an inf or NaN makes the sum one): one NumPy call
        if dirs_body.ndim != 2 or dirs_body.shape[1] != 3 or not (
                math.isfinite(float(dirs_body.sum())) or np.isfinite(dirs_body).all()):
            raise ValueError(f"directions must be an (N, 3) finite array, got shape {dirs_body.shape}")
        n = len(dirs_body)
        if n == 0 or self._ngeom == 0:
            return np.full(n, -1.0) if distances else np.zeros(n, dtype=bool)
        s = self._ray_data
        if s is None or not self._rays_rigid:
            # the kinematics of the bus at the identity pose; when every occluder is fixed to the
            # bus (or the world), their poses never change: computed once, on data of the rays' own
            if s is None:
                s = self._ray_data = mujoco.MjData(m)
                self._ray_data_address = s._address
                self._rays_rigid = _occluders_rigid(m, self._bus)
            s.qpos[:] = self.data.qpos
            s.qpos[self._qpos_bus : self._qpos_bus + 7] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
            mujoco.mj_kinematics(m, s)
        group = _OCCLUDER_MASK
        geomid = np.empty(n, dtype=np.int32)  # (mj_multiRay writes every entry of both)
        dist_out = np.empty(n)
        vec = (dirs_body if dirs_body.dtype == _F8 and dirs_body.flags.c_contiguous
               else np.ascontiguousarray(dirs_body, dtype=float)).ravel()
        if origin_body.dtype != _F8:
            origin_body = origin_body.astype(float)
        mujoco.mj_multiRay(m, s, origin_body, vec, group, 1, -1, geomid, dist_out, None, n, 1e9)
        return dist_out if distances else dist_out >= 0.0

    # ----------------------------------------------------------- save/restore
    def state(self) -> SpacecraftState:
        buf = np.zeros(self._state_size)
        mujoco.mj_getState(self.model, self.data, buf, mujoco.mjtState.mjSTATE_INTEGRATION)
        return SpacecraftState(
            t_ns=self.t_ns,
            mujoco_state=buf.tobytes(),
            controllers=self.wheel_bank.state(),
            motor_torques_nm=tuple(self._motor.tolist()),
            friction_torques_nm=tuple(self._friction.tolist()),
            clipped_nm=tuple(self._clipped.tolist()),
        )

    def restore(self, state: SpacecraftState) -> None:
        buf = np.frombuffer(state.mujoco_state, dtype=float)
        if buf.size != self._state_size:
            raise ValueError(f"state does not belong to this model: {buf.size} values, expected {self._state_size}")
        mujoco.mj_setState(self.model, self.data, buf.copy(), mujoco.mjtState.mjSTATE_INTEGRATION)
        self.t_ns = state.t_ns
        self.wheel_bank.restore(state.controllers)
        self._motor[:] = state.motor_torques_nm
        self._friction[:] = state.friction_torques_nm
        self._clipped[:] = state.clipped_nm


_F8 = np.dtype(np.float64)
_OCCLUDER_MASK = np.zeros(6, dtype=np.uint8)
_OCCLUDER_MASK[OCCLUDER_GROUP] = 1
_OCCLUDER_MASK.setflags(write=False)


def _occluders_rigid(m: mujoco.MjModel, bus: int) -> bool:
    """Whether every occluder geom (group ``OCCLUDER_GROUP``) hangs on the bus or the world by
    bodies without joints or mocap: with the bus at the identity pose their poses are fixed."""
    for g in range(m.ngeom):
        if m.geom_group[g] != OCCLUDER_GROUP:
            continue
        b = int(m.geom_bodyid[g])
        while b not in (bus, 0):
            if m.body_jntnum[b] != 0 or m.body_mocapid[b] >= 0:
                return False
            b = int(m.body_parentid[b])
    return True


def _is_descendant(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        body = m.body_parentid[body]
        if body == ancestor:
            return True
    return False
