"""Immersed-boundary pieces (dpib_taichi.coupling.ib) and the rigid intruder
(dpib_taichi.physics.intruder), against hand results.

* Marker count N_L = ceil((pi/3)(3 (D/h)^2 + 1)): 80 at D/h = 5 (Uhlmann 2005's one-cell shell);
  dV_l = (pi h/3)(3 D_m^2 + h^2)/N_L with D_m = D - 2 r_d h.
* Markers on the sphere |X_l - X_c| = D/2 - r_d h (to 1e-15 relative); golden-spiral spacing:
  nearest-neighbour distance between 0.5 h and 1.5 h at D/h = 5, 8, 16.
* Roma kernel: sum_j phi(s - j) = 1, sum_j (s - j) phi(s - j) = 0, sum_j phi^2 = 1/2 for any s
  (to 1e-14); the device function equals the numpy twin; support 1.5 cells.
* Interpolation of constant and linear face fields to the markers is exact (1e-12 of the
  field scale) for a sphere away from the walls.
* Spreading conserves momentum: sum_f f_f V_c = sum_l F_l dV_l per component (1e-13 relative),
  in the interior and for a sphere against a box corner (folded weights).
* A step: the force spread to the grid equals minus the recorded reaction (round-off), the
  predictor slip at the markers falls with the multi-direct-forcing passes (measured: 41%, 21%,
  6.8% of the marker speed after 1, 2, 4 passes), and
  F_fluid - F_ib = rho V_p (dV/dt - g) (rigid-body internal term plus buoyancy, internal="rigid").
* Internal fraction alpha_f (internal="grid", Kempe and Froehlich 2012): sum_f alpha_f V_c = V_p
  on each face grid within 5e-4 (measured at most 1.4e-4 over 50 random centres, D/h = 5), the
  device equals its numpy twin (1e-12); a uniform field u0 gives int u dV = V_p u0 (the same
  bound) and int r x u dV = 0 (1e-3 V_p R |u0|); a rigid rotation gives int r x u dV =
  (2/5) V_p R^2 Omega within 10% (measured +8% at D/h = 5: the face-centre point values with the
  cut-cell fractions overweight the surface, +3% at D/h = 8). A step with internal="grid":
  F_fluid - F_ib = rho (P^{n+1} - P^n)/dt - rho V_p g with P the integral before (primed from
  the gas at rest: 0) and after the step (round-off; after an impulsive start the gas inside
  moves at 0.41 of the sphere's velocity: measured); the checkpoint round trip of the history.
* Intruder: m = rho pi D^3/6, I = (2/5) m R^2; velocity Verlet is exact for a constant force
  (free flight); fixed stays put; prescribed moves at its velocity.

One grid, one flow solver, one coupler for the module (Taichi compiles per instance).
"""
import math

import numpy as np
import pytest
import taichi as ti

from dpib_taichi.coupling.ib import (IBCoupler, internal_fraction_np, marker_count, marker_volume,
                                     roma_phi, roma_phi_np, shell_volume, sphere_markers)
from dpib_taichi.physics.fluid.flow import FlowSolver
from dpib_taichi.physics.fluid.grid import Grid
from dpib_taichi.physics.intruder import Intruder, sphere_inertia, sphere_mass

H = 0.002
D = 5 * H
CELLS = (14, 14, 14)
SIZE = tuple(n * H for n in CELLS)
CENTRE = (0.0141, 0.0137, 0.0144)   # off the grid nodes on purpose
RHO, MU = 1.2, 1.8e-5
G = (0.0, 0.0, -9.81)
RD = 0.3


@pytest.fixture(scope="module")
def ib():
    grid = Grid(CELLS, SIZE, ib=True)
    flow = FlowSolver(grid, RHO, MU, gravity=G, walls=("x-", "x+", "y-", "y+", "z-", "z+"),
                      solver="mgpcg", tol=1e-10)
    body = Intruder(D, 2500.0, CENTRE, velocity=(0.0, 0.0, -0.05), mode="prescribed",
                    gravity=G)
    return IBCoupler(grid, flow, body, RHO, n_md=2, retraction=RD, internal="rigid")


# ----------------------------------------------------------------------------- markers

def test_marker_count_and_volume():
    assert marker_count(5 * H, H) == 80
    for q in (4, 5, 8, 12.5, 16):
        n = marker_count(q * H, H)
        exact = math.pi / 3 * (3 * q * q + 1)
        assert n == math.ceil(exact) and n - 1 < exact <= n
    # shell of one cell around the sphere: (4 pi/3)((R + h/2)^3 - (R - h/2)^3)
    R = D / 2
    assert shell_volume(D, H) == pytest.approx(4 * math.pi / 3 * ((R + H / 2) ** 3 - (R - H / 2) ** 3),
                                               rel=1e-14)
    assert marker_volume(D, H) == pytest.approx(math.pi * H / 3 * (3 * D * D + H * H) / 80, rel=1e-14)
    assert marker_volume(D, H) / H ** 3 == pytest.approx(0.99484, abs=1e-5)
    Dm = D - 2 * RD * H
    assert marker_volume(D, H, RD) == pytest.approx(math.pi * H / 3 * (3 * Dm * Dm + H * H) / 80,
                                                    rel=1e-14)


def test_markers_on_the_retracted_sphere(ib):
    X = ib.marker_positions()
    assert X.shape == (80, 3)
    r = np.linalg.norm(X - np.asarray(CENTRE), axis=1)
    np.testing.assert_allclose(r, D / 2 - RD * H, rtol=1e-13)
    assert abs(X.mean(axis=0) - np.asarray(CENTRE)).max() < 0.02 * D  # balanced lattice


@pytest.mark.parametrize("q", [5, 8, 16])
def test_marker_spacing_about_one_cell(q):
    n = marker_count(q * H, H)
    X = sphere_markers(n, q * H / 2)
    d = np.linalg.norm(X[:, None, :] - X[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    nn = d.min(axis=1)
    assert nn.min() > 0.5 * H, nn.min() / H
    assert nn.max() < 1.5 * H, nn.max() / H


# ----------------------------------------------------------------------------- kernel

def test_roma_kernel_moments():
    s = np.linspace(-0.5, 0.5, 101)[:, None]
    j = np.arange(-3, 4)[None, :]
    r = s - j
    w = roma_phi_np(r)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose((r * w).sum(axis=1), 0.0, atol=1e-14)
    np.testing.assert_allclose((w * w).sum(axis=1), 0.5, atol=1e-14)
    assert np.all(roma_phi_np(np.array([1.5, 1.6, -2.0, 3.0])) == 0.0)
    assert roma_phi_np(0.0) == pytest.approx(2.0 / 3.0)
    assert roma_phi_np(0.5) == pytest.approx(0.5)          # both branches meet
    assert roma_phi_np(1.0) == pytest.approx(1.0 / 6.0)


@ti.kernel
def _eval_phi(r: ti.types.ndarray(), out: ti.types.ndarray()):
    for i in range(r.shape[0]):
        out[i] = roma_phi(r[i])


def test_device_kernel_matches_numpy():
    r = np.linspace(-2.0, 2.0, 401)
    out = np.zeros_like(r)
    _eval_phi(r, out)
    np.testing.assert_allclose(out, roma_phi_np(r), atol=1e-15)


# ----------------------------------------------------------------------------- transfers

def _face_coords(c):
    shape = list(CELLS)
    shape[c] += 1
    axes = [(np.arange(shape[d]) + (0.0 if d == c else 0.5)) * H for d in range(3)]
    return np.meshgrid(*axes, indexing="ij")


def _set_linear(ib, a, b):
    """Face component c = a[c] + b[c] . x on its own face grid."""
    for c, f in enumerate((ib.grid.u, ib.grid.v, ib.grid.w)):
        x = _face_coords(c)
        f.from_numpy(a[c] + sum(b[c][d] * x[d] for d in range(3)))


def test_interpolation_exact_for_constant_and_linear(ib):
    X = ib.marker_positions()
    a = np.array([0.3, -0.7, 1.1])
    _set_linear(ib, a, np.zeros((3, 3)))
    np.testing.assert_allclose(ib.interpolate("u"), np.tile(a, (80, 1)), rtol=0, atol=1e-14)
    b = np.array([[2.0, -1.0, 0.5], [0.3, 4.0, -2.0], [-1.5, 0.7, 3.0]])  # 1/s
    _set_linear(ib, a, b)
    exact = a[None, :] + X @ b.T
    np.testing.assert_allclose(ib.interpolate("u"), exact, rtol=0, atol=1e-13)


@pytest.mark.parametrize("where", ["interior", "corner"])
def test_spread_conserves_momentum(ib, where):
    body = ib.body
    centre = CENTRE if where == "interior" else (0.6 * D, 0.6 * D, SIZE[2] - 0.55 * D)
    body.set_state(centre, (0.0, 0.0, -0.05))
    try:
        F = np.random.default_rng(3).normal(size=(80, 3)) * 1e3  # N/m^3
        ib.spread(F)
        g = ib.grid
        spread = np.array([f.to_numpy().sum() for f in (g.f_ib_x, g.f_ib_y, g.f_ib_z)]) \
            * g.cell_volume
        markers = F.sum(axis=0) * ib.dV
        np.testing.assert_allclose(spread, markers, rtol=1e-13, atol=1e-13 * np.abs(F).sum() * ib.dV)
    finally:
        body.set_state(CENTRE, (0.0, 0.0, -0.05))


# ----------------------------------------------------------------------------- the step

def test_step_force_balance_slip_and_internal_term(ib):
    flow, body, g = ib.flow, ib.body, ib.grid
    dt = 1e-3
    V0 = np.array([0.0, 0.0, -0.05])
    slips = []
    for n_md in (1, 2, 4):
        ib.n_md = n_md
        flow.set_uniform((0.0, 0.0, 0.0))
        body.set_state(CENTRE, V0)
        ib.reset_history()
        F, T = ib.step(dt)
        # predictor slip after the last forcing pass (u_star holds the last re-predict)
        slips.append(np.abs(V0[None, :] - ib.interpolate("star")).max())
        spread = np.array([f.to_numpy().sum() for f in (g.f_ib_x, g.f_ib_y, g.f_ib_z)]) \
            * g.cell_volume
        f_ib = ib.force_ib[None].to_numpy()
        np.testing.assert_allclose(spread, -f_ib, rtol=1e-12, atol=1e-14 * np.abs(f_ib).max())
        # first step: no internal-fluid term, only buoyancy -rho V_p g
        np.testing.assert_allclose(F - f_ib, -RHO * body.volume * np.asarray(G), rtol=1e-12)
    ib.n_md = 2
    assert slips[0] < 0.6 * abs(V0[2])          # single forcing removes most of the slip
    assert slips[1] < 0.6 * slips[0] and slips[2] < 0.6 * slips[1], slips  # 0.52, 0.32
    assert F[2] > 0.0                           # the gas resists the downward motion
    # second step with a changed velocity: internal term rho V_p dV/dt
    V1 = np.array([0.01, 0.0, -0.06])
    body.set_state(body.state()["position"], V1)
    F, T = ib.step(dt)
    f_ib = ib.force_ib[None].to_numpy()
    expect = RHO * body.volume * ((V1 - V0) / dt - np.asarray(G))
    np.testing.assert_allclose(F - f_ib, expect, rtol=1e-12)
    np.testing.assert_allclose(T, ib.torque_ib[None].to_numpy(), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(body.state()["force_fluid"], F, rtol=0, atol=0)


# ----------------------------------------------------------------------------- internal fluid

def _face_rel(c, X):
    return np.stack(_face_coords(c), axis=-1) - np.asarray(X)


def test_internal_volume_fraction(ib):
    body = ib.body
    rng = np.random.default_rng(7)
    try:
        errs = []
        for k in range(50):
            X = np.asarray(CENTRE) + rng.uniform(-H, H, 3)
            body.set_state(X, (0.0, 0.0, -0.05))
            vol, _ = ib.internal_integral("ones")
            errs.append(vol / body.volume - 1.0)
            if k < 2:  # the device sum equals the numpy twin
                twin = [internal_fraction_np(_face_rel(c, X), (H, H, H), D / 2).sum() * H ** 3
                        for c in range(3)]
                np.testing.assert_allclose(vol, twin, rtol=1e-12)
        assert np.abs(errs).max() < 5e-4, np.abs(errs).max()
        a = internal_fraction_np(np.array([[0.0, 0.0, 0.0], [D, 0.0, 0.0]]), (H, H, H), D / 2)
        np.testing.assert_array_equal(a, [1.0, 0.0])
    finally:
        body.set_state(CENTRE, (0.0, 0.0, -0.05))


def test_internal_integral_uniform_and_rotation(ib):
    body = ib.body
    R, Vp = D / 2, body.volume
    u0 = np.array([0.3, -0.7, 1.1])
    _set_linear(ib, u0, np.zeros((3, 3)))
    P, L = ib.internal_integral("u")
    np.testing.assert_allclose(P, Vp * u0, rtol=5e-4)
    assert np.abs(L).max() < 1e-3 * Vp * R * np.abs(u0).max()
    # rigid rotation about the centre: u = Omega x (x - X_c), on each face grid
    Om = np.array([3.0, -5.0, 8.0])  # rad/s
    for c, f in enumerate((ib.grid.u, ib.grid.v, ib.grid.w)):
        f.from_numpy(np.cross(Om, _face_rel(c, CENTRE))[..., c])
    P, L = ib.internal_integral("u")
    ratio = L / (0.4 * Vp * R * R * Om)
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio
    assert np.abs(P).max() < 1e-3 * Vp * R * np.abs(Om).max()


def test_internal_integrals_by_column_equal_the_serial_sum(ib):
    """The GPU's form of the support box's integrals (a thread per column of faces, the columns
    then in order) against the CPU's serial sum face by face, whichever arch this runs on (the
    module's coupler has its arch's form, the other is built here). Tolerance 1e-13 of the
    summed magnitudes (the same terms, added in another order), for the volume (q = 1) and for
    a random gas field, at sphere centres off the nodes."""
    body = ib.body
    other = IBCoupler(ib.grid, ib.flow, body, RHO, n_md=2, retraction=RD, internal="rigid",
                      integrate_by_column=not ib.integrate_by_column)
    serial, by_col = (other, ib) if ib.integrate_by_column else (ib, other)
    assert by_col.integrate_by_column and not serial.integrate_by_column
    rng = np.random.default_rng(11)
    for c, f in enumerate((ib.grid.u, ib.grid.v, ib.grid.w)):
        f.from_numpy(rng.standard_normal(f.shape))
    try:
        for _ in range(3):
            body.set_state(np.asarray(CENTRE) + rng.uniform(-H, H, 3), (0.0, 0.0, -0.05))
            for which in ("ones", "u"):
                P, L = serial.internal_integral(which)
                Pc, Lc = by_col.internal_integral(which)
                scale = body.volume * (1.0 if which == "ones" else 4.0)
                np.testing.assert_allclose(Pc, P, rtol=0, atol=1e-13 * scale)
                np.testing.assert_allclose(Lc, L, rtol=0, atol=1e-13 * scale * D)
                assert np.abs(P).max() > 0.0
    finally:
        body.set_state(CENTRE, (0.0, 0.0, -0.05))


def test_grid_internal_step_and_history(ib):
    flow, body = ib.flow, ib.body
    dt = 1e-3
    V0 = np.array([0.0, 0.0, -0.05])
    ib.internal = "grid"
    try:
        flow.set_uniform((0.0, 0.0, 0.0))
        body.set_state(CENTRE, V0)
        ib.reset_history()
        np.testing.assert_allclose(body.state()["force_fluid"], -RHO * body.volume * np.asarray(G),
                                   rtol=1e-15)
        F, T = ib.step(dt)
        P1 = ib.u_int[None].to_numpy()
        f_ib = ib.force_ib[None].to_numpy()
        # primed from the gas at rest: P^n = 0
        np.testing.assert_allclose(F - f_ib, RHO * (P1 / dt - body.volume * np.asarray(G)),
                                   rtol=1e-12)
        # the gas inside lags the impulsively started sphere (measured 0.41 of V_p V0 after this
        # one step with n_md = 2, where the rigid approximation takes 1)
        assert 0.2 < P1[2] / (body.volume * V0[2]) < 1.0, P1[2] / (body.volume * V0[2])
        hist = ib.checkpoint()
        assert int(hist["primed"]) == 2
        np.testing.assert_array_equal(hist["u_int_prev"], P1)
        V1 = np.array([0.01, 0.0, -0.06])
        body.set_state(body.state()["position"], V1)
        F, T = ib.step(dt)
        P2, L2 = ib.u_int[None].to_numpy(), ib.l_int[None].to_numpy()
        f_ib, t_ib = ib.force_ib[None].to_numpy(), ib.torque_ib[None].to_numpy()
        np.testing.assert_allclose(F - f_ib, RHO * ((P2 - P1) / dt - body.volume * np.asarray(G)),
                                   rtol=1e-12)
        np.testing.assert_allclose(T - t_ib, RHO * (L2 - hist["l_int_prev"]) / dt, rtol=1e-12,
                                   atol=1e-12 * np.abs(T).max())
        # restore: the history comes back
        ib.restore(hist)
        np.testing.assert_array_equal(ib.u_int_prev[None].to_numpy(), P1)
        assert ib.checkpoint()["primed"] == 2
    finally:
        ib.internal = "rigid"


# ----------------------------------------------------------------------------- intruder

def test_intruder_mass_and_modes():
    assert sphere_mass(0.01, 7800.0) == pytest.approx(7800.0 * math.pi * 1e-6 / 6, rel=1e-15)
    assert sphere_inertia(0.01, 7800.0) == pytest.approx(0.4 * sphere_mass(0.01, 7800.0) * 2.5e-5,
                                                         rel=1e-15)
    with pytest.raises(ValueError, match="mode"):
        Intruder(0.01, 7800.0, (0, 0, 0), mode="floating")
    g = (0.0, 0.0, -9.81)
    free = Intruder(0.01, 7800.0, (0.01, 0.02, 0.03), velocity=(0.1, 0.0, 0.5), mode="free",
                    gravity=g)
    fc = np.array([0.0, 0.002, 0.0])
    free.f_contact[None] = fc.tolist()
    free.t_contact[None] = [1e-7, 0.0, 0.0]
    dt, n = 1e-3, 50
    for _ in range(n):
        free.advance(dt)
    t = n * dt
    a = np.asarray(g) + fc / free.mass
    st = free.state()
    np.testing.assert_allclose(st["velocity"], np.array([0.1, 0.0, 0.5]) + a * t, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st["position"], np.array([0.01, 0.02, 0.03]) + np.array([0.1, 0.0, 0.5]) * t
                               + 0.5 * a * t * t, rtol=1e-12, atol=1e-15)
    assert st["angular_velocity"][0] == pytest.approx(1e-7 / free.inertia * t, rel=1e-12)
    fixed = Intruder(0.01, 7800.0, (0.01, 0.02, 0.03), velocity=(1.0, 1.0, 1.0), mode="fixed")
    fixed.f_contact[None] = [1.0, 1.0, 1.0]
    fixed.kick_drift(dt)
    fixed.kick(dt)
    assert np.all(fixed.state()["velocity"] == 0.0)
    np.testing.assert_array_equal(fixed.state()["position"], [0.01, 0.02, 0.03])
    pres = Intruder(0.01, 7800.0, (0.0, 0.0, 0.1), velocity=(0.0, 0.0, -2.0), mode="prescribed")
    pres.f_contact[None] = [0.0, 0.0, 5.0]
    for _ in range(10):
        pres.advance(dt)
    np.testing.assert_allclose(pres.state()["velocity"], [0.0, 0.0, -2.0], rtol=0)
    np.testing.assert_allclose(pres.state()["position"], [0.0, 0.0, 0.1 - 2.0 * 10 * dt], rtol=1e-13)
