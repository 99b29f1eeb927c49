"""C functions that compiled kernels call directly, by their address in a library already loaded.

Some NumPy and MuJoCo calls on tiny arrays cost more in their Python bindings than in their C:
a ``v @ w`` of two 3-vectors is ~1 us of dispatch around a few ns of ``cblas_ddot``, an
``mj_step`` ~1-3 us of binding around ~18 us of RK4. Kernels that want the very same arithmetic
without the binding call the C function itself, found here:

* :func:`blas_symbol` — a symbol of the OpenBLAS that NumPy's wheel ships and has loaded
  (``numpy.libs/libscipy_openblas64_*``, whose ``scipy_cblas_*64_`` functions NumPy's
  ``_multiarray_umath`` imports): calling the function NumPy calls, with the arguments NumPy passes,
  gives NumPy's bits whatever kernel OpenBLAS picked for this CPU;
* :func:`mujoco_symbol` — a symbol of the ``libmujoco`` the ``mujoco`` package has loaded.

Both look only at libraries already in the process (``RTLD_NOLOAD``: never a second copy) and give
None when the library is not there (another BLAS, another platform); every caller then keeps its
NumPy / binding path, which is what the kernels reproduce.

The intrinsics (:func:`ddot`, :func:`gemv_rows`, :func:`times_transpose`, :func:`call_void2`,
:func:`call_double1`) are
the calls themselves, for ``numba.njit`` code, with the argument lists NumPy's ``dot`` / ``matmul``
use for C-contiguous float64 operands. What the bindings do beyond the call is skipped: a MuJoCo
*error* inside a function called this way takes MuJoCo's default handler (print, exit) instead of
the binding's Python ``FatalError``, so callers use it only where the model can raise none.
"""

from __future__ import annotations

import ctypes
import glob
import os

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["BLAS", "blas_symbol", "call_double1", "call_void2", "ddot", "gemv_rows", "loaded_symbol", "mujoco_symbol",
           "times_transpose"]

_ROW_MAJOR, _COL_MAJOR, _NO_TRANS, _TRANS = 101, 102, 111, 112  # CBLAS_ORDER, CBLAS_TRANSPOSE


def loaded_symbol(pattern: str, name: str) -> int | None:
    """The address of ``name`` in the first already-loaded library matching the glob ``pattern``
    (``RTLD_NOLOAD``: a library not yet in the process is not loaded), or None."""
    noload = getattr(os, "RTLD_NOLOAD", None)
    if noload is None:
        return None
    for path in sorted(glob.glob(pattern)):
        try:
            lib = ctypes.CDLL(path, mode=noload | os.RTLD_LAZY)
            return ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
        except (OSError, AttributeError):
            continue
    return None


def blas_symbol(name: str) -> int | None:
    """The address of ``name`` (e.g. ``scipy_cblas_ddot64_``) in the OpenBLAS NumPy has loaded, or None."""
    libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    return loaded_symbol(os.path.join(libs, "libscipy_openblas64_*.so*"), name)


def mujoco_symbol(name: str) -> int | None:
    """The address of ``name`` (e.g. ``mj_step``) in the ``libmujoco`` the ``mujoco`` package has loaded, or None."""
    import mujoco  # (only the world's kernels need it; imported when they ask)

    return loaded_symbol(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"), name)


def _blas() -> tuple[int, int, int] | None:
    found = tuple(blas_symbol(f"scipy_cblas_{name}64_") for name in ("ddot", "dgemv", "dgemm"))
    return None if None in found else found


BLAS: tuple[int, int, int] | None = _blas()
"""NumPy's ``(cblas_ddot, cblas_dgemv, cblas_dgemm)`` (64-bit integers), or None without them."""


@intrinsic
def ddot(typingctx, fn, x, y):
    """``((double (*)(int64, double*, int64, double*, int64)) fn)(len(x), x, 1, y, 1)`` for two
    contiguous float64 vectors (NumPy's ``x.dot(y)`` is ``0.0 +`` this)."""
    sig = types.float64(types.int64, x, y)

    def codegen(context, builder, signature, args):
        f64p, i64 = ir.DoubleType().as_pointer(), ir.IntType(64)
        f = builder.inttoptr(args[0], ir.FunctionType(ir.DoubleType(), [i64, f64p, i64, f64p, i64]).as_pointer())
        xa = context.make_array(signature.args[1])(context, builder, args[1])
        ya = context.make_array(signature.args[2])(context, builder, args[2])
        one = ir.Constant(i64, 1)
        return builder.call(f, [builder.extract_value(xa.shape, 0), xa.data, one, ya.data, one])

    return sig, codegen


def _gemv_type():
    f64p, i64, i32, f64 = ir.DoubleType().as_pointer(), ir.IntType(64), ir.IntType(32), ir.DoubleType()
    return ir.FunctionType(ir.VoidType(), [i32, i32, i64, i64, f64, f64p, i64, f64p, i64, f64, f64p, i64])


def _gemv_args(rows, a, x, y):
    i64, i32, f64 = ir.IntType(64), ir.IntType(32), ir.DoubleType()
    three, one = ir.Constant(i64, 3), ir.Constant(i64, 1)
    return [ir.Constant(i32, _COL_MAJOR), ir.Constant(i32, _TRANS), three, rows, ir.Constant(f64, 1.0), a, three, x,
            one, ir.Constant(f64, 0.0), y, one]


@intrinsic
def gemv_rows(typingctx, fn, a, x, y):
    """``y = a @ x`` for a C-contiguous (N, 3) ``a`` (N >= 2; N = 3 is NumPy's matrix-vector case)
    as NumPy's matmul calls BLAS for it: ``cblas_dgemv(ColMajor, Trans, 3, N, 1, a, 3, x, 1, 0, y, 1)``."""
    sig = types.void(types.int64, a, x, y)

    def codegen(context, builder, signature, args):
        f = builder.inttoptr(args[0], _gemv_type().as_pointer())
        aa, xa, ya = (context.make_array(t)(context, builder, v) for t, v in zip(signature.args[1:], args[1:],
                                                                                  strict=True))
        builder.call(f, _gemv_args(builder.extract_value(aa.shape, 0), aa.data, xa.data, ya.data))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def times_transpose(typingctx, gemm, gemv, a, c, out):
    """``out = a @ c.T`` for C-contiguous (N, 3) ``a`` (N >= 1) and (3, 3) ``c``, as NumPy's matmul
    calls BLAS: ``dgemm(RowMajor, NoTrans, Trans, N, 3, 3, 1, a, 3, c, 3, 0, out, 3)`` for N >= 2
    rows; for one row (its vector-matrix case) ``dgemv(ColMajor, Trans, 3, 3, 1, c, 3, a, 1, 0, out, 1)``."""
    sig = types.void(types.int64, types.int64, a, c, out)

    def codegen(context, builder, signature, args):
        f64p, i64, i32, f64 = ir.DoubleType().as_pointer(), ir.IntType(64), ir.IntType(32), ir.DoubleType()
        aa, ca, oa = (context.make_array(t)(context, builder, v)
                      for t, v in zip(signature.args[2:], args[2:], strict=True))
        rows = builder.extract_value(aa.shape, 0)
        three, one = ir.Constant(i64, 3), ir.Constant(i64, 1)
        gemm_t = ir.FunctionType(ir.VoidType(), [i32, i32, i32, i64, i64, i64, f64, f64p, i64, f64p, i64, f64, f64p,
                                                 i64])
        with builder.if_else(builder.icmp_signed(">", rows, one)) as (many, single):
            with many:
                f = builder.inttoptr(args[0], gemm_t.as_pointer())
                builder.call(f, [ir.Constant(i32, _ROW_MAJOR), ir.Constant(i32, _NO_TRANS), ir.Constant(i32, _TRANS),
                                 rows, three, three, ir.Constant(f64, 1.0), aa.data, three, ca.data, three,
                                 ir.Constant(f64, 0.0), oa.data, three])
            with single:
                f = builder.inttoptr(args[1], _gemv_type().as_pointer())
                builder.call(f, _gemv_args(three, ca.data, aa.data, oa.data))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def call_void2(typingctx, fn, a, b):
    """``((void (*)(void*, void*)) fn)(a, b)`` for three integer addresses (e.g. ``mj_step(m, d)``)."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        f = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [ptr, ptr]).as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def call_double1(typingctx, fn, x):
    """``((double (*)(double)) fn)(x)`` (e.g. scipy's ``ndtri``, from ``numba.extending.get_cython_function_address``;
    the address a run-time argument: one compiled in would stop Numba caching the kernel)."""
    sig = types.float64(types.int64, types.float64)

    def codegen(context, builder, signature, args):
        f = builder.inttoptr(args[0], ir.FunctionType(ir.DoubleType(), [ir.DoubleType()]).as_pointer())
        return builder.call(f, [args[1]])

    return sig, codegen
