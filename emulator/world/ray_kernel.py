"""The occlusion rays of one frame in one compiled call: the directions into the bus frame and
MuJoCo's ``mj_multiRay``.

``Spacecraft.ray_distances`` turned a frame's (N, 3) sensor-frame directions into the bus frame
(NumPy's matmul with the mount's matrix), checked them, allocated the outputs and called the
``mujoco`` binding of ``mj_multiRay``: ~8 NumPy and binding calls around ~6 us of ray casting.
:func:`cast` does it in one call, with NumPy's own BLAS (``dgemm`` for N >= 2 rows, ``dgemv``
for one, with the arguments NumPy's matmul passes for a C-contiguous (N, 3) times a transposed
C-contiguous (3, 3)) and MuJoCo's C ``mj_multiRay``, each by its address in the library already
loaded: the same bits and the same hits (tests/emulator/world/test_ray_kernel.py).
``mj_multiRay`` raises no MuJoCo error for the spacecraft's ray data (two arena allocations of
the geometry's size); without the libraries the NumPy path is used.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from emulator.native import BLAS, mujoco_symbol, times_transpose

__all__ = ["RAY_ADDRESSES", "cast"]


def _addresses() -> tuple[int, int, int] | None:
    ray = mujoco_symbol("mj_multiRay")
    return None if BLAS is None or ray is None else (BLAS[2], BLAS[1], ray)


RAY_ADDRESSES: tuple[int, int, int] | None = _addresses()
"""(NumPy's ``cblas_dgemm``, ``cblas_dgemv``, MuJoCo's ``mj_multiRay``), or None."""




@intrinsic
def _multi_ray(typingctx, fn, model, data, pnt, vec, group, geomid, dist):
    """``mj_multiRay(model, data, pnt, vec, group, 1, -1, geomid, dist, NULL, len(dist), 1e9)``."""
    sig = types.void(types.int64, types.int64, types.int64, pnt, vec, group, geomid, dist)

    def codegen(context, builder, signature, args):
        i8p, f64p, i32p = ir.IntType(8).as_pointer(), ir.DoubleType().as_pointer(), ir.IntType(32).as_pointer()
        i8, i32, f64 = ir.IntType(8), ir.IntType(32), ir.DoubleType()
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p, f64p, f64p, i8p, i8, i32, i32p, f64p, f64p, i32, f64])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        pa, va, ga, ia, da = (context.make_array(t)(context, builder, v)
                              for t, v in zip(signature.args[3:], args[3:], strict=True))
        n = builder.trunc(builder.extract_value(da.shape, 0), i32)
        builder.call(f, [builder.inttoptr(args[1], i8p), builder.inttoptr(args[2], i8p), pa.data, va.data,
                         builder.bitcast(ga.data, i8p), ir.Constant(i8, 1), ir.Constant(i32, -1), ia.data, da.data,
                         ir.Constant(f64p, None), n, ir.Constant(f64, 1e9)])
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True)
def cast(addresses: tuple, model: int, data: int, dirs_sensor: np.ndarray, mount: np.ndarray, origin: np.ndarray,
         group: np.ndarray):
    """The ray casts of ``Spacecraft.ray_distances`` for C-contiguous (N, 3) sensor-frame directions
    (N >= 1): ``dirs_sensor @ mount.T`` into the bus frame, then ``mj_multiRay`` from ``origin``.
    Returns (the distances, -1 for no hit; whether no ray hit; whether every direction was finite
    — if not, nothing was cast)."""
    n = dirs_sensor.shape[0]
    body = np.empty((n, 3))
    times_transpose(addresses[0], addresses[1], dirs_sensor, mount, body)
    dist = np.empty(n)
    for i in range(n):
        for j in range(3):
            if not np.isfinite(body[i, j]):
                return dist, False, False
    geomid = np.empty(n, np.int32)
    _multi_ray(addresses[2], model, data, origin, body, group, geomid, dist)
    none = True
    for i in range(n):
        if not dist[i] < 0.0:  # (a NaN counts as a hit here, as NumPy's max would make it)
            none = False
    return dist, none, True
