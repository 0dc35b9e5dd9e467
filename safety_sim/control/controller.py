"""The optimisation-based joint-velocity controller of Fig. 3 (Eqs. 7-10), one update per 1 ms.

:func:`control_step` reads the state, scales the reference by the braking capability (the
paper's online modulation, α), advances the reference plug-in by α·Δt, forms Eq. (7) and
Eq. (9), intersects the velocity bounds of Eq. (10) (Table I's q̇_max, a joint-position
look-ahead and the safety policy's |q̇_bound|, inline in :func:`kernels.qp_setup`) and solves
Eq. (10) with MuJoCo's box-constrained QP solver ``mju_boxQP`` (projected Newton with an exact
active set). Its answer is checked against the optimality conditions and the solver restarted
from it when it stopped short (see :func:`solve_eq10`). A failed or non-finite solve never
reaches the robot: the braking stop of :func:`fallback_command` is sent instead.

The pose error uses MuJoCo's quaternion routines (log(R_d Rᵀ) = R · log(Rᵀ R_d)). The test
oracle ``tests/oracles/piqp_controller.py`` states the same problem with ``mink.lie`` and solves
it with piqp; ``tests/test_controller.py`` compares the commands on recorded states.

:class:`QpController` holds the constants and work arrays the kernel uses; the step owns its
state (the last command, the reference's state).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim import mjc
from safety_sim.braking import JointLimits
from safety_sim.control import kernels as kn

FloatArray = NDArray[np.float64]
BOUND_TOL_RAD_S = 1e-7  # an answer this far outside its box is rejected
MAX_RESTARTS = 20  # of mju_boxQP from its own answer before the answer counts as a failure
POSITION_MARGIN_RAD = 0.02  # the joint-position limits, shrunk by this
LOOKAHEAD_S = 0.05  # the joint-position look-ahead: gap / lookahead and sqrt(2 q̈_max gap)
# The reference plug-in's output: position [m] (3), twist scaled by α (6), nominal twist (6).
REF_POS, REF_TWIST, REF_NOMINAL, N_REF_OUT = 0, 3, 9, 15


def _vec(values: tuple[float, ...]) -> FloatArray:
    return np.array(values, dtype=np.float64)


@dataclass(frozen=True)
class TaskGains:
    """Gains of Eqs. (7) and (9) (Eq. 11): K_p [1/s] (6,), K_reg [1/s] (7,), ω_reg."""

    kp_per_s: FloatArray = field(default_factory=lambda: _vec((20, 20, 20, 40, 40, 40)))
    kp_reg_per_s: FloatArray = field(default_factory=lambda: _vec((5,) * 7))
    w_reg: float = 1e-7


def pack_constants(limits: JointLimits, gains: TaskGains) -> FloatArray:
    """The kernels' constant array K (rows named in :mod:`~safety_sim.control.kernels`): the
    gains of Eqs. (7) and (9) with q_reg = the middle of the range, Table I and the
    joint-position look-ahead."""
    n = limits.n
    K = np.zeros((kn.N_CONST, max(n, 6)))
    K[kn.KP_REG_Q_REG] = gains.kp_reg_per_s * limits.q_mid_rad
    K[kn.KP, :6] = gains.kp_per_s
    K[kn.KP_REG] = gains.kp_reg_per_s
    K[kn.SCALARS, kn.W_REG] = gains.w_reg
    K[kn.Q_MAX_M] = limits.q_max_rad - POSITION_MARGIN_RAD
    K[kn.Q_MIN_M] = limits.q_min_rad + POSITION_MARGIN_RAD
    K[kn.CAP] = limits.qd_max_rad_s
    K[kn.TWO_A] = 2.0 * limits.qdd_max_rad_s2
    K[kn.SCALARS, kn.INV_LOOKAHEAD] = 1.0 / LOOKAHEAD_S
    return K


class QpController:
    """Constants and work arrays of :func:`control_step` for the site ``site_id`` of a robot
    with dofs ``dof_adr`` (n,). ``modulate``: the online time scaling (else α = 1)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        site_id: int,
        dof_adr: NDArray[np.int_],
        limits: JointLimits,
        gains: TaskGains | None = None,
        modulate: bool = True,
    ) -> None:
        n = limits.n
        self.site_id, self.limits, self.modulate = int(site_id), limits, modulate
        self.dof_adr = np.ascontiguousarray(dof_adr, dtype=np.int64)
        self.jac = np.zeros((6, model.nv))  # mj_jacSite: translational rows 0-2, rotational 3-5
        self.JJ = np.zeros((6 + n, n))  # J (rows 0-5) and JᵀJ (rows 6..)
        self.P = np.zeros((n, n))
        self.R = np.zeros((n, n + 7))  # mju_boxQP's workspace
        self.W = np.zeros((kn.N_ROWS, max(n, 6)))  # rows named in kernels
        self.K = pack_constants(limits, gains or TaskGains())
        self.qdd_max = np.ascontiguousarray(limits.qdd_max_rad_s2, dtype=float)

    def arrays(self, data: mujoco.MjData) -> tuple:
        """What :func:`control_step` takes as ``ctrl``."""
        mode = kn.MODULATE if self.modulate else kn.FULL_SPEED
        return (self.site_id, data.site_xpos, data.site_xmat, self.jac, self.JJ, self.P, self.R,
                self.W, self.K, self.dof_adr, mode, self.qdd_max)  # fmt: skip


@njit(cache=True)
def control_step(  # type: ignore[no-untyped-def]
    m, d, dt, ctrl, ref, ref_io, quat_des, q, qd, bound, have, last_cmd, clock,
):  # fmt: skip
    """One update. ``ref`` = (function, params, state, status) of the reference plug-in,
    ``ref_io`` (2 + N_REF_OUT,) its inputs [α, Δt] and output (the nominal twist at the current
    τ must be in its REF_NOMINAL slots on entry). Returns (command, lower, upper [rad/s] (n,),
    α, tracking error [m], fallback, rank, restarts, the update's time [µs], reference status);
    ``last_cmd`` gets the command."""
    site, site_xpos, site_xmat, jac, JJ, P, R, W, K, cdof, mode, qdd_max = ctrl
    fn, params, state = ref
    n = len(q)
    t0 = mjc.now_us(clock)
    mjc.mj_jacSite(
        mjc.ptr(m), mjc.ptr(d), mjc.ptr(jac[0:3].ctypes.data), mjc.ptr(jac[3:6].ctypes.data), site
    )
    io_in, io_out = ref_io[:2], ref_io[2:]
    nominal = io_out[REF_NOMINAL:N_REF_OUT]
    alpha = kn.jacobian_and_scaling(jac, cdof, nominal, bound, JJ, mode if have else kn.HOLD)
    io_in[0], io_in[1] = alpha, dt
    status = fn(params.ctypes, state.ctypes, io_in.ctypes, io_out.ctypes)
    err_m = kn.qp_setup(
        JJ, site_xpos, site_xmat, site, io_out[REF_POS:REF_TWIST], quat_des,
        io_out[REF_TWIST:REF_NOMINAL], q, qd, bound, last_cmd, K, P, W,
    )  # fmt: skip
    rank, restarts = solve_eq10(W, P, R, n)
    dev = W[kn.NORMS, kn.OUT_OF_BOX] if rank >= 0 else np.inf
    fallback = not (rank >= 0 and dev <= BOUND_TOL_RAD_S)
    cmd = W[kn.CMD, :n].copy()
    lower, upper = W[kn.LO, :n].copy(), W[kn.HI, :n].copy()
    if fallback:
        fallback_command(last_cmd, lower, upper, qdd_max, dt, cmd)
    for j in range(n):
        last_cmd[j] = cmd[j]
    us = mjc.now_us(clock) - t0
    return cmd, lower, upper, alpha, err_m, fallback, rank, restarts, us, status


@njit(cache=True)
def fallback_command(last_cmd, lower, upper, qdd_max, dt, out):  # type: ignore[no-untyped-def]
    """What is sent when a QP answer is rejected: the maximum-deceleration stop (each joint's
    command falls by q̈_max·Δt toward zero), kept inside the bounds widened to contain 0 (so
    stopping is always allowed); a NaN bound constrains nothing."""
    for i in range(len(out)):
        x = last_cmd[i]
        a = abs(x) - qdd_max[i] * dt
        a = a if (a >= 0.0 or a != a) else 0.0
        s = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else (0.0 if x == 0.0 else x))
        stop = s * a
        lo = -np.inf if lower[i] != lower[i] else min(lower[i], 0.0)
        hi = np.inf if upper[i] != upper[i] else max(upper[i], 0.0)
        v = stop if (stop >= lo or stop != stop) else lo
        v = v if (v <= hi or v != v) else hi
        out[i] = v


@njit(cache=True)
def solve_eq10(W, P, R, n):  # type: ignore[no-untyped-def]
    """Eq. (10) by ``mju_boxQP``: x ← argmin ½ xᵀPx + cᵀx over [LO, HI_QP] (rows of ``W``),
    warm-started from row X; ``R`` is the solver's (n, n + 7) workspace. Returns (rank,
    restarts); rank −1 is a failure. With rank ≥ 0, row CMD holds the answer clipped into the
    true box and NORMS[OUT_OF_BOX] how far outside it the answer was.

    mju_boxQP can stop short of the optimum on these ill-conditioned problems (ω_reg = 1e-7):
    its answer is checked against the optimality conditions (``kernels.kkt_residual``) and the
    solver restarted from it, which converges (1-5 restarts in the cases seen,
    ``tests/data/boxqp_stalls.npz``); when that stalls a second time, from 0, which does not
    repeat the stall (a state of tests/test_controller.py); an answer still short of
    ``KKT_ACCEPT`` after ``MAX_RESTARTS`` is rejected like a failure (the braking stop)."""
    p = mjc.ptr
    x, c = W[kn.X, :n], W[kn.C, :n]
    lo, hi = W[kn.LO, :n], W[kn.HI_QP, :n]
    args = (p(x.ctypes.data), p(R.ctypes.data), p(0), p(P.ctypes.data), p(c.ctypes.data))
    rank = mjc.mju_boxQP(args[0], args[1], args[2], args[3], args[4], n,
                         p(lo.ctypes.data), p(hi.ctypes.data))  # fmt: skip
    restarts = 0
    while rank >= 0:
        W[kn.NORMS, kn.OUT_OF_BOX] = kn.clip_command(W, n)  # the answer clipped into row CMD
        residual = kn.kkt_residual(P, W, n)
        if residual <= kn.KKT_TOL:
            break
        if residual == np.inf:  # NaN in the problem
            return -1, restarts
        if restarts == MAX_RESTARTS:
            return (rank if residual <= kn.KKT_ACCEPT else -1), restarts
        if restarts == 1:  # a restart from its own answer stalled again: start from 0 instead
            x[:] = 0.0  # (inside every box of Eq. 10), which does not repeat that stall
        rank = mjc.mju_boxQP(args[0], args[1], args[2], args[3], args[4], n,
                             p(lo.ctypes.data), p(hi.ctypes.data))  # fmt: skip
        restarts += 1
    return rank, restarts
