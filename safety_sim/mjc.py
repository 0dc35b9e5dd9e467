"""MuJoCo's C functions, callable from numba kernels (nopython mode).

The Python bindings convert their arguments at every call; a compiled loop that steps the
simulator calls the C library directly instead. The functions are declared by symbol name
(``numba.types.ExternalFunction``) and resolved in ``libmujoco`` (the library the ``mujoco``
package ships and its bindings use), which is loaded into LLVM's symbol table once: kernels
that call them can be cached like any other, since the cache refers to symbols, not addresses.

Pointers: ``model_ptr``/``data_ptr`` are ``MjModel._address``/``MjData._address`` (ints);
arrays go in as ``arr.ctypes.data``, converted by :func:`ptr`. ``AVAILABLE`` is False when the
library file is not found (then nothing here may be called; callers keep the Python path).
"""

from __future__ import annotations

import glob
import os

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numpy.typing import NDArray

_PATTERNS = ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")


def _library() -> str | None:
    """Path of the ``libmujoco`` next to the ``mujoco`` package's bindings, if there is one."""
    here = os.path.dirname(mujoco.__file__)
    for pattern in _PATTERNS:
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[0]
    return None


LIBRARY = _library()
AVAILABLE = LIBRARY is not None
if LIBRARY is not None:
    llvm.load_library_permanently(LIBRARY)

_p, _i, _d, _v = types.voidptr, types.intc, types.float64, types.void

# void mj_step1(const mjModel* m, mjData* d) and mj_step2: mj_step split around the controls
mj_step1 = types.ExternalFunction("mj_step1", _v(_p, _p))
mj_step2 = types.ExternalFunction("mj_step2", _v(_p, _p))
# void mj_jacSite(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int site)
mj_jacSite = types.ExternalFunction("mj_jacSite", _v(_p, _p, _p, _p, _i))  # noqa: N816 (the C name)
# void mj_mulM(const mjModel* m, const mjData* d, mjtNum* res, const mjtNum* vec)
mj_mulM = types.ExternalFunction("mj_mulM", _v(_p, _p, _p, _p))  # noqa: N816
# mjtNum mj_geomDistance(const mjModel* m, mjData* d, int g1, int g2, mjtNum distmax,
#                        mjtNum fromto[6])
mj_geomDistance = types.ExternalFunction("mj_geomDistance", _d(_p, _p, _i, _i, _d, _p))  # noqa: N816
# int mju_boxQP(mjtNum* res, mjtNum* R, int* index, const mjtNum* H, const mjtNum* g, int n,
#               const mjtNum* lower, const mjtNum* upper)
mju_boxQP = types.ExternalFunction("mju_boxQP", _i(_p, _p, _p, _p, _p, _i, _p, _p))  # noqa: N816


@intrinsic
def ptr(typingctx, address):  # type: ignore[no-untyped-def]
    """``void*`` from an integer address (``arr.ctypes.data``, ``MjData._address``; 0 = NULL)."""
    sig = types.voidptr(address)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return sig, codegen


@intrinsic
def float_ptr(typingctx, address):  # type: ignore[no-untyped-def]
    """``double*`` from an integer address: an array of MjData (e.g. ``qfrc_bias``) or of the
    caller's, for ``numba.carray`` in a kernel that holds addresses, not arrays."""
    sig = types.CPointer(types.float64)(address)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return sig, codegen


# int clock_gettime(clockid_t clk, struct timespec* tp), from the C library (already loaded):
# the compiled loop times its controller updates with it (update_us), as the Python loop does
# with time.perf_counter (CLOCK_MONOTONIC on Linux).
CLOCK_MONOTONIC = 1  # Linux's id
clock_gettime = types.ExternalFunction("clock_gettime", _i(_i, _p))


@njit(cache=True)
def now_us(buf: NDArray[np.int64]) -> float:
    """CLOCK_MONOTONIC [µs]; ``buf`` is a (2,) int64 scratch array (a struct timespec)."""
    clock_gettime(CLOCK_MONOTONIC, ptr(buf.ctypes.data))  # type: ignore[call-overload, call-arg]
    return buf[0] * 1e6 + buf[1] * 1e-3
