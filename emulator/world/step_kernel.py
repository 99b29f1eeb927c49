"""A frame's dynamics substeps in one compiled call: the substep inputs and MuJoCo's ``mj_step``.

``Spacecraft.step_to`` advances ten 10 ms RK4 substeps a 10 Hz frame. Each substep was two
calls from Python, the compiled inputs (:func:`emulator.world.substep_kernel.substep_inputs`,
~3 us, all of it numba's dispatch of its 17 arguments) and ``mujoco.mj_step`` (~18 us of C),
plus the loop's own Python: ~8 us a substep beyond MuJoCo's arithmetic. :func:`substeps` runs
the whole-step part of the loop in one compiled call that calls MuJoCo's C ``mj_step`` itself,
through its address in the very ``libmujoco`` the ``mujoco`` package has loaded
(:data:`MJ_STEP_ADDRESS`, found with ``RTLD_NOLOAD``: never a second copy of the library).

The same C function on the same ``mjModel`` / ``mjData`` with the same inputs, in the same
order: the same bits as the Python loop (tests/emulator/world/test_step_kernel.py compares
them). What differs is only what a MuJoCo *error* would do: the ``mujoco`` bindings turn one
into a Python ``FatalError``; called from here it would take MuJoCo's default handler (print,
exit). ``mj_step`` raises none for the spacecraft's model (no contacts, no constraints, fixed
arena use: an unstable state is a warning and an automatic reset, as in Python), so the fast
path is taken only for it: :class:`~emulator.world.spacecraft.Spacecraft` uses it for whole
nominal substeps with the compiled gravity gradient (the shipped scenarios), and the Python loop
otherwise (a shortened last step, the Python disturbance torques, no library found).
"""

from __future__ import annotations

import numba
import numpy as np

from emulator.native import call_void2, mujoco_symbol
from emulator.world.substep_kernel import substep_inputs

__all__ = ["MJ_STEP_ADDRESS", "substeps"]


MJ_STEP_ADDRESS: int | None = mujoco_symbol("mj_step")
"""Where MuJoCo's C ``mj_step(const mjModel*, mjData*)`` is (None: the Python loop only)."""


@numba.njit(cache=True, nogil=True)
def substeps(mj_step: int, model: int, data: int, n: int, qvel: np.ndarray, ctrl: np.ndarray, qfrc: np.ndarray,
             dof: np.ndarray, act: np.ndarray, par: np.ndarray, state: np.ndarray, motor: np.ndarray,
             friction: np.ndarray, dt: float, gg_out: np.ndarray, qpos: np.ndarray, q0: int,
             inertia: np.ndarray, kep: np.ndarray, epoch: float, t_ns: int, dt_ns: int, mu: float) -> int:
    """``n`` substeps of ``dt`` s (``dt_ns`` ns) from ``t_ns``: each one's inputs
    (:func:`~emulator.world.substep_kernel.substep_inputs` at ``epoch + t * 1e-9``, as the Python
    loop evaluates it) then ``mj_step(model, data)`` (``mj_step``, ``model`` and ``data``: their
    addresses). The arrays are views of ``data``'s own (written by both). Returns the new time (ns)."""
    t = t_ns
    for _ in range(n):
        substep_inputs(qvel, ctrl, qfrc, dof, act, par, state, motor, friction, dt,
                       gg_out, qpos, q0, inertia, kep, epoch + t * 1e-9, mu)
        call_void2(mj_step, model, data)
        t += dt_ns
    return t
