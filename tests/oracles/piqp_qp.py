"""Eq. (10) as a box-constrained QP, built apart from solving it.

min_q̇ ‖v_des − J q̇‖² + ω_reg ‖q̇_reg − q̇‖²  s.t.  lower ≤ q̇ ≤ upper
⇔ min ½ q̇ᵀ P q̇ + cᵀ q̇ with P = 2(JᵀJ + ω_reg I), c = −2(Jᵀ v_des + ω_reg q̇_reg).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import piqp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BoxQp:
    P: FloatArray  # (n, n), symmetric positive definite
    c: FloatArray  # (n,)
    lower: FloatArray  # (n,)
    upper: FloatArray  # (n,)


def build_qp(
    jacobian: FloatArray,
    v_des: FloatArray,
    qd_reg: FloatArray,
    w_reg: float,
    lower: FloatArray,
    upper: FloatArray,
) -> BoxQp:
    n = jacobian.shape[1]
    P = 2.0 * (jacobian.T @ jacobian + w_reg * np.eye(n))
    c = -2.0 * (jacobian.T @ v_des + w_reg * qd_reg)
    return BoxQp(P=P, c=c, lower=lower, upper=upper)


@dataclass(frozen=True)
class QpSolution:
    found: bool
    x: FloatArray  # (n,)
    solve_time_s: float
    status: str
    polished: bool = False  # x is the exact minimiser found from piqp's answer (see polish)


def polish(qp: BoxQp, x: FloatArray, near: float = 1e-7, max_iter: int = 50) -> FloatArray | None:
    """The exact minimiser, by a primal active-set method started from an approximate answer
    ``x`` (piqp's), or None when it does not terminate.

    The flattest direction of Eq. (10) has curvature 2 ω_reg = 2e-7: an interior-point answer
    whose optimality residual is ~1e-12 can lie ~5e-6 rad/s from the optimum along it. Here
    the joints within ``near`` of a bound their gradient Px + c pushes against (and those in a
    box narrower than ``near``) start fixed at it; each iteration solves P_FF x_F = −(c_F +
    P_FA x_A) for the free joints exactly, steps toward that point until a bound blocks (the
    blocking joint is fixed), and at a feasible point frees the fixed joint whose multiplier
    has the wrong sign, until none has (the textbook method for a strictly convex QP; with a
    good start it ends in one or two solves).
    """
    P, c, lo, hi = qp.P, qp.c, qp.lower, qp.upper
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    x = np.clip(x, lo, hi)
    g = P @ x + c
    pinned = hi - lo <= near
    ws = np.zeros(len(c), dtype=int)  # -1 fixed at the lower bound, +1 at the upper, 0 free
    ws[((x - lo <= near) & (g >= 0)) | pinned] = -1
    ws[(hi - x <= near) & (g < 0) & ~pinned] = 1
    x = np.where(ws < 0, lo, np.where(ws > 0, hi, x))
    eps = 1e-14 * (1.0 + float(np.max(np.abs(c))))
    for _ in range(max_iter):
        free, fixed = ws == 0, ws != 0
        target = x.copy()
        if free.any():
            rhs = -(c[free] + P[np.ix_(free, fixed)] @ x[fixed])
            target[free] = np.linalg.solve(P[np.ix_(free, free)], rhs)
        below, above = free & (target < lo), free & (target > hi)
        if not (below.any() or above.any()):
            x = target
            g = P @ x + c
            lam = np.where(ws < 0, g, np.where(ws > 0, -g, np.inf))  # >= 0 at the optimum
            lam[pinned] = np.inf
            j = int(np.argmin(lam))
            if lam[j] >= -eps:
                return x
            ws[j] = 0
            continue
        d = target - x
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(below, (lo - x) / d, np.where(above, (hi - x) / d, np.inf))
        j = int(np.argmin(t))
        x = x + max(0.0, min(1.0, float(t[j]))) * d
        x[j], ws[j] = (lo[j], -1) if below[j] else (hi[j], 1)
        x = np.clip(x, lo, hi)
    return None


class PiqpBoxSolver:
    """piqp's dense solver, set up on the first problem and updated in place afterwards.

    The null space of Eq. (10) is weighted only by ω_reg = 1e-7, so loose tolerances leave it
    undetermined: with piqp's default tolerances the answer is up to 5e-2 rad/s from the exact
    minimiser, with 1e-10 still 3e-3. With these settings (residuals 1e-12, duality gap 1e-15)
    it agrees with a bounded-variable least-squares reference to ~4e-7 rad/s in about 11
    iterations (a duality gap of 1e-14 left 3e-6 rad/s on some controller states, 1e-16 runs
    into max_iter on random problems), and to rounding once :func:`polish` has refined it
    (``polish=True``; tests/test_controller.py).
    """

    def __init__(
        self,
        n: int,
        eps_abs: float = 1e-12,
        eps_rel: float = 1e-13,
        eps_gap: float = 1e-15,
        polish: bool = True,
    ) -> None:
        self.n, self.polish = n, polish
        self._solver = piqp.DenseSolver()
        st = self._solver.settings
        st.eps_abs, st.eps_rel = eps_abs, eps_rel
        st.check_duality_gap = True
        st.eps_duality_gap_abs = st.eps_duality_gap_rel = eps_gap
        st.max_iter = 200
        self._set_up = False

    def solve(self, qp: BoxQp) -> QpSolution:
        t0 = time.perf_counter()
        P = np.asfortranarray(qp.P)
        if not self._set_up:
            self._solver.setup(P, qp.c, x_l=qp.lower, x_u=qp.upper)
            self._set_up = True
        else:
            self._solver.update(P=P, c=qp.c, x_l=qp.lower, x_u=qp.upper)
        status = self._solver.solve()
        x = np.array(self._solver.result.x)
        found = status == piqp.PIQP_SOLVED and bool(np.all(np.isfinite(x)))
        exact = polish(qp, x) if (found and self.polish) else None
        if exact is not None:
            x = exact
        dt = time.perf_counter() - t0
        return QpSolution(found, x, dt, str(status), exact is not None)
