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


class PiqpBoxSolver:
    """piqp's dense solver, set up on the first problem and updated in place afterwards.

    The null space of Eq. (10) is weighted only by ω_reg = 1e-7, so loose tolerances leave it
    undetermined: with piqp's default tolerances the answer is up to 5e-2 rad/s from the exact
    minimiser, with 1e-10 still 3e-3. With these settings (residuals 1e-12, duality gap 1e-14)
    it agrees with a bounded-variable least-squares reference to 4e-7 rad/s in about 10
    iterations (tests/test_control.py).
    """

    def __init__(self, n: int, eps_abs: float = 1e-12, eps_rel: float = 1e-13) -> None:
        self.n = n
        self._solver = piqp.DenseSolver()
        st = self._solver.settings
        st.eps_abs, st.eps_rel = eps_abs, eps_rel
        st.check_duality_gap = True
        st.eps_duality_gap_abs = st.eps_duality_gap_rel = 1e-14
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
        dt = time.perf_counter() - t0
        found = status == piqp.PIQP_SOLVED and bool(np.all(np.isfinite(x)))
        return QpSolution(found=found, x=x, solve_time_s=dt, status=str(status))
