"""The compiled substep loop (emulator/world/step_kernel.py) and the constraint-free model's
``mjDSBL_CONSTRAINT``: the same bits as the Python loop of ``substep_inputs`` + ``mujoco.mj_step``
on the model as built, written out here (the loop the spacecraft ran before)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.world import Spacecraft, SpacecraftConfig, WheelMode, build_mjcf
from emulator.world import disturbances as dist
from emulator.world.step_kernel import MJ_STEP_ADDRESS
from emulator.world.substep_kernel import substep_inputs

CFG = SpacecraftConfig(
    initial_body_from_icrf_xyzw=tuple(Rotation.from_euler("zyx", [0.4, 0.2, -1.0]).as_quat()),
    initial_rate_body_rad_s=(0.02, -0.01, 0.03),  # a tumble: the gravity gradient's attitude changes
    initial_wheel_speeds_rad_s=(20.0, -10.0, 5.0, 0.0),
    gravity_gradient=True,
)


def _reference_step_to(sc: Spacecraft, t_ns: int) -> None:
    """The Python substep loop: inputs, then ``mujoco.mj_step``, one substep at a time."""
    m, d = sc.model, sc.data
    nominal = m.opt.timestep
    par, state = sc._pack_wheels()
    qvel, ctrl, qfrc, dof, act = sc._substep_args
    gg_out, qpos, q0, inertia, kep = sc._gg_kernel_args
    t = sc.t_ns
    while t < t_ns:
        dt_ns = min(t_ns - t, sc._dt_ns)
        dt_s = nominal if dt_ns == sc._dt_ns else dt_ns * 1e-9
        m.opt.timestep = dt_s
        substep_inputs(qvel, ctrl, qfrc, dof, act, par, state, sc._motor, sc._friction, dt_s,
                       gg_out, qpos, q0, inertia, kep, sc._epoch_unix_s + t * 1e-9, dist.EARTH_MU_M3_S2)
        mujoco.mj_step(m, d)
        t += dt_ns
    m.opt.timestep = nominal
    sc.t_ns = t
    sc._unpack_wheels(state)


def _state(sc: Spacecraft) -> bytes:
    d = sc.data
    return b"".join(a.tobytes() for a in (d.qpos, d.qvel, d.qacc, d.ctrl, d.qfrc_applied, d.xfrc_applied,
                                          sc._motor, sc._friction)) + repr(sc.wheel_bank.state()).encode()


def _commands(sc: Spacecraft, k: int) -> None:
    if k == 2:
        sc.set_wheel_commands(np.array([0.01, -0.004, 0.0, 0.002]))
    if k == 5:
        sc.set_wheel_mode(0, WheelMode.SPEED, 40.0)
        sc.set_wheel_mode(1, WheelMode.MOMENTUM, 0.02)
    if k == 9:
        sc.set_wheel_mode(2, WheelMode.IDLE)


def test_the_compiled_loop_is_taken_and_gives_the_python_loops_bits():
    assert MJ_STEP_ADDRESS is not None  # Linux: the package's own libmujoco, found
    with open("/proc/self/maps") as f:
        maps = {line.split()[-1] for line in f if "libmujoco" in line}
    assert len(maps) == 1  # one copy of the library in the process, not a second one
    fast, ref = Spacecraft(CFG), Spacecraft(CFG)
    assert fast._compiled_steps
    ref.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)  # the model as built
    assert fast.model.opt.disableflags != ref.model.opt.disableflags
    t = 0
    for k in range(14):
        _commands(fast, k)
        _commands(ref, k)
        t += 100_000_000 if k != 7 else 123_456_789  # one frame off the 10 ms grid: a shortened last step
        fast.step_to(t)
        _reference_step_to(ref, t)
        assert fast.t_ns == ref.t_ns == t
        assert _state(fast) == _state(ref), f"frame {k}"
    assert not np.array_equal(ref.data.qvel[6:], np.array(CFG.initial_wheel_speeds_rad_s))  # the wheels moved


def test_constraints_are_skipped_only_on_a_constraint_free_model(tmp_path):
    flag = int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    assert Spacecraft(CFG).model.opt.disableflags & flag
    # a user MJCF whose first wheel's hinge has a range: a joint limit, a constraint: left on
    xml = build_mjcf(CFG).replace('type="hinge" axis="0 0 1"', 'type="hinge" axis="0 0 1" range="-1e6 1e6"', 1)
    path = tmp_path / "limited.xml"
    path.write_text(xml)
    limited = Spacecraft(CFG, mjcf_path=str(path))
    assert limited.model.jnt_limited.any()
    assert not limited.model.opt.disableflags & flag


@pytest.mark.parametrize("python_torque", [False, True])
def test_the_python_disturbance_path_keeps_the_python_loop(python_torque):
    cfg = dataclasses.replace(CFG, srp=python_torque)
    sc = Spacecraft(cfg)
    assert sc._compiled_steps is (not python_torque)
    sc.step_to(250_000_000)
    assert sc.t_ns == 250_000_000
