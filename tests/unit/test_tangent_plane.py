"""The tangential spring's frame rotation: laws.rotate_into_plane and its use in laws.spring_dashpot.

Reference (laws.py docstring; Cundall-Strack history as in Xu et al. 2013, Eqs. 3-4): before the
spring is advanced, the stored displacement d_t is turned into the current tangent plane (normal
n) by projecting it, d_p = d_t - (d_t . n) n, and rescaling to its old length,
d = |d_t| d_p / |d_p|. Hence
- the result is normal to n and as long as d_t (to round-off: 1e-12 relative);
- when n turns by an angle theta about an axis e in the old tangent plane and d_t is normal to e,
  the result is d_t rigidly turned by theta about e (d_p = cos(theta) R_e(theta) d_t); a d_t along
  e is left as it is;
- a d_t already in the plane comes back unchanged (bitwise when d_t . n is exactly 0, else to
  1e-15 relative) and a zero d_t stays zero (a new contact has nothing to turn).

spring_dashpot with zero relative velocity (v_half = v_rel = 0: v_n = 0, v_t = 0) and overlap
delta > 0 is in contact over the whole window (phi = 1) and, when k_t |d_t| <= mu k_n delta (no
slip), returns
    f_n = k_n delta,  d_t_new = rotate_into_plane(d_t_old, n),  F_t = -k_t d_t_new
(the dashpots and the advance v_t dt vanish). A contact whose normal turns steadily therefore
keeps a spring of constant length in the current tangent plane at every call: no spurious
growth or decay of the stored displacement (relative 1e-12 per call, 1e-12 after 2000 calls:
round-off of about 1e-16 per call).

Fast: Python scope (ti.pyfunc), plus one small kernel for the compiled (f64) path.
"""

import math

import numpy as np
import pytest
import taichi as ti

from dpib_taichi.physics.dem.laws import rotate_into_plane, spring_dashpot, vec3

TOL = 1e-12
# Table 1 contact (Xu et al. 2013) for a 0.5 mm glass pair: k_n = 100 N/m, k_t from e_n, e_t
K_N, E_N, E_T, MU = 100.0, 0.97, 0.33, 0.1
K_T = 2.0 / 7.0 * K_N * (math.pi ** 2 + math.log(E_T) ** 2) / (math.pi ** 2 + math.log(E_N) ** 2)
ETA_N, ETA_T = 1.2e-3, 5.6e-4  # kg/s; they multiply v_n, v_t = 0 here
DT = 1e-6


def V(a):
    return ti.Vector([float(x) for x in a])


def A(v):
    return np.asarray(v.to_numpy() if hasattr(v, "to_numpy") else v, dtype=float)


def rot(axis, theta):
    """Rotation matrix about a unit axis (Rodrigues)."""
    e = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def frame(seed):
    """A random old normal n0 and a random unit axis e normal to it."""
    rng = np.random.default_rng(seed)
    n0 = unit(rng.normal(size=3))
    e = unit(np.cross(n0, rng.normal(size=3)))
    return n0, e, rng


ANGLES = [1e-8, 1e-3, 0.1, 0.7, 1.4]


@pytest.mark.parametrize("theta", ANGLES)
def test_result_is_in_the_new_plane_and_keeps_its_length(theta):
    """Random stored d_t (in the old plane, and a general one), normal turned by theta:
    |d . n| <= 1e-12 |d_t| and ||d| - |d_t|| <= 1e-12 |d_t|."""
    for seed in range(5):
        n0, e, rng = frame(seed)
        n1 = rot(e, theta) @ n0
        d_plane = 2e-5 * unit(np.cross(n0, rng.normal(size=3)))  # in the old tangent plane
        d_general = 2e-5 * unit(rng.normal(size=3))
        if abs(unit(d_general) @ n1) > 0.9:  # keep clear of d_t along the new normal
            d_general = d_plane
        for d_t in (d_plane, d_general):
            d = A(rotate_into_plane(V(d_t), V(n1)))
            L = np.linalg.norm(d_t)
            assert abs(d @ n1) <= TOL * L, (theta, seed, abs(d @ n1) / L)
            assert abs(np.linalg.norm(d) - L) <= TOL * L, (theta, seed, np.linalg.norm(d) / L - 1)


@pytest.mark.parametrize("theta", ANGLES)
def test_turning_the_normal_turns_the_spring_rigidly(theta):
    """d_t normal to the turn axis e: the result is R_e(theta) d_t; d_t along e: unchanged
    (relative 1e-12)."""
    for seed in range(5):
        n0, e, _ = frame(seed)
        R = rot(e, theta)
        n1 = R @ n0
        d_t = 3e-6 * unit(np.cross(e, n0))  # in the old plane, normal to the axis
        d = A(rotate_into_plane(V(d_t), V(n1)))
        assert np.linalg.norm(d - R @ d_t) <= TOL * np.linalg.norm(d_t), (theta, seed)
        d_t = 3e-6 * e  # along the axis: in both planes
        d = A(rotate_into_plane(V(d_t), V(n1)))
        assert np.linalg.norm(d - d_t) <= TOL * np.linalg.norm(d_t), (theta, seed)


def test_in_plane_displacement_is_returned_unchanged():
    """d_t . n exactly 0 (n along z): bitwise the same; a d_t built in the plane of a random n:
    the same to 1e-15 relative (only d_t . n ~ 1e-17 |d_t| of round-off to remove)."""
    d = A(rotate_into_plane(V([1.5e-5, -2.5e-5, 0.0]), V([0.0, 0.0, 1.0])))
    assert np.array_equal(d, [1.5e-5, -2.5e-5, 0.0])
    for seed in range(20):
        n, e, rng = frame(seed)
        d_t = 1e-5 * rng.uniform(0.1, 3.0) * e
        d = A(rotate_into_plane(V(d_t), V(n)))
        assert np.linalg.norm(d - d_t) <= 1e-15 * np.linalg.norm(d_t), seed


def test_zero_displacement_stays_zero():
    """A new contact (d_t = 0) has nothing to turn: exactly zero, not NaN (no 0/0 in the rescale)."""
    for n in ([0.0, 0.0, 1.0], unit([1.0, -2.0, 0.5])):
        d = A(rotate_into_plane(V([0.0, 0.0, 0.0]), V(n)))
        assert np.array_equal(d, [0.0, 0.0, 0.0])


def _sd(delta, n, d_old):
    """spring_dashpot at zero relative velocity: returns f_n, F_t, d_t, phi as floats / arrays."""
    zero = V([0.0, 0.0, 0.0])
    f_n, f_t, d_t, phi = spring_dashpot(delta, V(n), zero, zero, V(d_old), K_N, K_T, ETA_N, ETA_T, MU, DT)
    return float(f_n), A(f_t), A(d_t), float(phi)


def test_spring_dashpot_at_rest_returns_the_turned_spring():
    """Zero relative velocity, delta = 1e-5 m, a stored d_t of 1 um tilted out of the plane by
    0.2 rad (k_t |d_t| = 3.1e-5 N < mu k_n delta = 1e-4 N: no slip): phi = 1, f_n = k_n delta,
    d_t = rotate_into_plane(d_t_old, n), F_t = -k_t d_t (1e-15 relative)."""
    n = unit([0.3, -0.4, 0.85])
    _, e, _ = frame(3)
    e = unit(e - (e @ n) * n)
    d_old = 1e-6 * (rot(np.cross(n, e), 0.2) @ e)  # out of the plane of n by 0.2 rad
    delta = 1e-5
    assert K_T * 1e-6 < MU * K_N * delta
    f_n, f_t, d_t, phi = _sd(delta, n, d_old)
    assert phi == 1.0
    assert f_n == pytest.approx(K_N * delta, rel=1e-15)
    expect = A(rotate_into_plane(V(d_old), V(n)))
    assert np.array_equal(d_t, expect)
    assert np.linalg.norm(f_t + K_T * d_t) <= 1e-15 * K_T * np.linalg.norm(d_t)
    # also a new contact: nothing stored, nothing sliding: no tangential force
    f_n, f_t, d_t, phi = _sd(delta, n, [0.0, 0.0, 0.0])
    assert phi == 1.0 and np.array_equal(d_t, [0.0] * 3) and np.array_equal(f_t, [0.0] * 3)


@pytest.mark.parametrize("cone", [math.pi / 2, math.pi / 3], ids=["rolling_great_circle", "precessing_cone"])
def test_steadily_turning_normal_keeps_the_spring_in_plane_and_its_length(cone):
    """A contact at rest whose normal turns 1 mrad per call about a fixed axis (cone = angle between
    axis and normal: pi/2 is a bead rolling round another on a great circle, pi/3 a precessing
    normal), 2000 calls (2 rad): at every call |d.n| <= 1e-12 |d0|, |d| = |d0| to 1e-12, f_n =
    k_n delta, F_t = -k_t d (no slip: k_t |d0| < mu k_n delta). On the great circle the spring
    turns with the normal: d = R(k w) d0 at the end (1e-12 relative)."""
    n0, e, rng = frame(21)
    axis = unit(math.cos(cone) * n0 + math.sin(cone) * e)
    w = 1e-3
    step = rot(axis, w)
    delta = 1e-5
    d0 = 2e-6 * unit(np.cross(n0, rng.normal(size=3)))  # in the first tangent plane
    if cone == math.pi / 2:
        d0 = 2e-6 * unit(np.cross(axis, n0))  # normal to the axis: it follows the rotation rigidly
    L = np.linalg.norm(d0)
    assert K_T * L < MU * K_N * delta
    n, d = n0.copy(), d0.copy()
    calls = 2000
    for k in range(1, calls + 1):
        n = step @ n
        f_n, f_t, d, phi = _sd(delta, n, d)
        assert phi == 1.0 and f_n == pytest.approx(K_N * delta, rel=1e-15), k
        assert abs(d @ n) <= TOL * L, (k, abs(d @ n) / L)
        assert abs(np.linalg.norm(d) - L) <= TOL * L, (k, np.linalg.norm(d) / L - 1)
        assert np.linalg.norm(f_t + K_T * d) <= 1e-15 * K_T * L, k
    if cone == math.pi / 2:
        assert np.linalg.norm(d - rot(axis, calls * w) @ d0) <= TOL * L


@ti.kernel
def _turn_all(d: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.types.ndarray(dtype=vec3, ndim=1),
              out: ti.types.ndarray(dtype=vec3, ndim=1)):
    for i in range(d.shape[0]):
        out[i] = rotate_into_plane(d[i], n[i])


def test_compiled_path_keeps_plane_and_length():
    """The same function inside a kernel (f64, as the pair loop calls it), 1000 random d_t and normals
    turned by up to 1.4 rad, plus zero rows: |d.n| and ||d| - |d_t|| <= 1e-12 |d_t|; zero stays
    zero; the kernel agrees with the Python path to 1e-15 relative."""
    rng = np.random.default_rng(5)
    m = 1000
    n0 = rng.normal(size=(m, 3))
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    d_t = np.cross(n0, rng.normal(size=(m, 3)))
    d_t *= (1e-5 * rng.uniform(0.1, 3.0, m) / np.linalg.norm(d_t, axis=1))[:, None]
    theta = rng.uniform(0.0, 1.4, m)
    e = np.cross(n0, rng.normal(size=(m, 3)))
    n1 = np.array([rot(e[i], theta[i]) @ n0[i] for i in range(m)])
    d_t[:10] = 0.0
    out = np.zeros_like(d_t)
    _turn_all(d_t, n1, out)
    L = np.linalg.norm(d_t, axis=1)
    assert np.array_equal(out[:10], np.zeros((10, 3)))
    assert np.all(np.abs(np.einsum("ij,ij->i", out, n1))[10:] <= TOL * L[10:])
    assert np.all(np.abs(np.linalg.norm(out, axis=1) - L)[10:] <= TOL * L[10:])
    for i in range(10, 60):
        py = A(rotate_into_plane(V(d_t[i]), V(n1[i])))
        assert np.linalg.norm(out[i] - py) <= 1e-15 * L[i] * 4, i
