"""safety_sim.mjc: MuJoCo's C functions from numba kernels give what the bindings give."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest
from numba import njit

from safety_sim import mjc

pytestmark = pytest.mark.skipif(not mjc.AVAILABLE, reason="libmujoco not found")


@njit(cache=True)
def _steps(m, d, n):  # type: ignore[no-untyped-def]
    for _ in range(n):
        mjc.mj_step1(mjc.ptr(m), mjc.ptr(d))
        mjc.mj_step2(mjc.ptr(m), mjc.ptr(d))


@njit(cache=True)
def _jac_mulm(m, d, jacp, jacr, site, res, vec):  # type: ignore[no-untyped-def]
    mjc.mj_jacSite(
        mjc.ptr(m), mjc.ptr(d), mjc.ptr(jacp.ctypes.data), mjc.ptr(jacr.ctypes.data), site
    )
    mjc.mj_mulM(mjc.ptr(m), mjc.ptr(d), mjc.ptr(res.ctypes.data), mjc.ptr(vec.ctypes.data))


@njit(cache=True)
def _distance(m, d, g1, g2, distmax, fromto):  # type: ignore[no-untyped-def]
    return mjc.mj_geomDistance(mjc.ptr(m), mjc.ptr(d), g1, g2, distmax, mjc.ptr(fromto.ctypes.data))


@njit(cache=True)
def _box_qp(res, R, H, g, lower, upper):  # type: ignore[no-untyped-def]
    p = mjc.ptr
    return mjc.mju_boxQP(
        p(res.ctypes.data), p(R.ctypes.data), p(0), p(H.ctypes.data), p(g.ctypes.data),
        len(g), p(lower.ctypes.data), p(upper.ctypes.data),
    )  # fmt: skip


@njit(cache=True)
def _now_ns(buf):  # type: ignore[no-untyped-def]
    mjc.clock_gettime(mjc.CLOCK_MONOTONIC, mjc.ptr(buf.ctypes.data))
    return buf[0] * 1_000_000_000 + buf[1]


def _pair(scene):
    m = scene.model
    a, b = mujoco.MjData(m), mujoco.MjData(m)
    for d in (a, b):
        d.qpos[:7] = [0.3, -0.4, 0.2, -2.0, 0.1, 1.7, 0.5]
        d.ctrl[:7] = [1.0, -2.0, 0.5, 3.0, 0.0, -1.0, 0.2]
        d.mocap_pos[:, 0] = 0.6
        mujoco.mj_forward(m, d)
    return m, a, b


def test_steps_equal_the_bindings(scene):
    m, a, b = _pair(scene)
    _steps(m._address, a._address, 200)
    for _ in range(200):
        mujoco.mj_step1(m, b)
        mujoco.mj_step2(m, b)
    assert a.time == b.time and a.time > 0
    assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)


def test_jacobian_and_mass_product_equal_the_bindings(scene):
    m, a, b = _pair(scene)
    site = scene.index.ee_site
    jp, jr, res = np.zeros((3, m.nv)), np.zeros((3, m.nv)), np.zeros(m.nv)
    vec = np.linspace(-1.0, 1.0, m.nv)
    _jac_mulm(m._address, a._address, jp, jr, site, res, vec)
    jp2, jr2, res2 = np.zeros((3, m.nv)), np.zeros((3, m.nv)), np.zeros(m.nv)
    mujoco.mj_jacSite(m, b, jp2, jr2, site)
    mujoco.mj_mulM(m, b, res2, vec)
    assert np.array_equal(jp, jp2) and np.array_equal(jr, jr2) and np.array_equal(res, res2)
    assert np.any(jp != 0.0) and np.any(res != 0.0)


def test_geom_distance_equals_the_bindings(scene):
    m, a, b = _pair(scene)
    h, r = int(scene.index.human_geoms[0]), int(scene.index.robot_collision_geoms[-1])
    f1, f2 = np.zeros(6), np.zeros(6)
    d1 = _distance(m._address, a._address, h, r, 10.0, f1)
    d2 = mujoco.mj_geomDistance(m, b, h, r, 10.0, f2)
    assert d1 == d2 and 0.0 < d1 < 10.0 and np.array_equal(f1, f2)


def test_box_qp_equals_the_bindings():
    rng = np.random.default_rng(4)
    for _ in range(20):
        a = rng.normal(size=(7, 7))
        H, g = a @ a.T + 0.1 * np.eye(7), rng.normal(size=7)
        lo, hi = -rng.uniform(0.01, 1.0, 7), rng.uniform(0.01, 1.0, 7)
        x1, x2 = np.zeros(7), np.zeros(7)
        r1 = _box_qp(x1, np.zeros(7 * 14), H, g, lo, hi)
        r2 = mujoco.mju_boxQP(x2, np.zeros((7, 14)), None, H, g, lo, hi)
        assert r1 == r2 and np.array_equal(x1, x2)


def test_clock_is_the_monotonic_clock():
    buf = np.zeros(2, dtype=np.int64)
    t0 = time.monotonic_ns()
    t = _now_ns(buf)
    t1 = time.monotonic_ns()
    assert t0 <= t <= t1
