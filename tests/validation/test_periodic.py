"""Periodic side boundaries (domain.periodic = ["x", "y"]): beads, gas and exchange wrap.

References:
- DEM: translation invariance. A head-on collision across the x seam (the beads on both sides
  of x = 0) while both beads also cross the y seam gives the same velocities, to round-off
  (1e-9 relative), as the same collision shifted by half a box into the interior; positions
  stay in [0, L) and total momentum is kept to round-off.
- DEM lists: on a box whose periodic x has the fewest binning cells (so the cells' columns run
  along the wrapped axis), the half lists are the brute-force ones over all pairs with the
  nearest-image distance, |d| < R_i + R_j + margin, owner = lower pid, in partner-pid order.
- Gas: gravity-driven flow along a periodic x between two no-slip walls (y = 0, H), free-slip
  in z, a closed box: the steady profile is the plane Poiseuille parabola
  u(y) = g y (H - y) / (2 nu), within 1% of its peak at 16 cells across (second-order scheme,
  the channel-flow test's tolerance), the same on every x-face (the seam face included).
- Pressure: div(a grad p) = b, periodic in x and y (Neumann z = 0, Dirichlet z = 1) with the
  manufactured p = sin(2 pi x) cos(2 pi y) cos(pi z/2), a = 1 + sin(2 pi x)/2 on the unit cube:
  observed order 2 +- 0.2 between 16^3, 32^3 and 64^3 (the walled Poisson test's criterion),
  CG and MGPCG agree to the tolerance, MGPCG iterations within 1.5x from 16^3 to 64^3.
- Exchange: the CIC voidage of beads straddling the seams adds up to the bead volume
  (round-off); the same beads shifted by one cell along x give the voidage field rolled by
  one cell (round-off); the drag on the beads is minus the gas source summed over the faces
  (round-off), with face n of a periodic axis counted once (it is face 0); the gas's pressure
  force -sum_f eps_f (grad p)_f V_c and the beads' sum_a -V_a (grad p)_a cancel along x and y
  (round-off: their sum telescopes to -sum_f (grad p)_f V_c = 0 over a period;
  coupling/exchange.py, Pressure).
- Scene checks: walls on a periodic axis, an intruder, an odd mgpcg cell count along a
  periodic axis, a periodic axis under 3 neighbour cells and the fcc start lattice are refused
  with the key named; so are beads cut by a wall (a periodic bed read into a walled box).
"""
import numpy as np

from tests.support import scene_from, started_model
from dpib_taichi.physics.fluid.flow import FlowSolver, flow_dt
from dpib_taichi.physics.fluid.grid import Grid

L = 0.004
CONTACT = dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.1)


def test_collision_across_the_seams_equals_one_inside():
    # pair A: beads at x = 0.35 mm and x = 3.65 mm, 0.7 mm apart across x = 0, closing at
    # 0.2 m/s; pair B: the same, shifted by (L/2, L/2); both drift at 0.5 m/s in y, so pair A
    # also crosses y = L during the run
    a = [[0.00035, 0.0035, 0.002], [L - 0.00035, 0.0035, 0.002]]
    b = [[0.00235, 0.0015, 0.002], [0.00165, 0.0015, 0.002]]
    vel = [[-0.1, 0.5, 0.0], [0.1, 0.5, 0.0]] * 2
    sc = scene_from(dict(size=[L, L, L], periodic=["x", "y"], gravity=[0.0, 0.0, 0.0]),
                    dict(diameter=5e-4, density=2500.0, positions=a + b, velocities=vel),
                    CONTACT, dict(end=0.003))
    assert sc.data["domain"]["walls"] == ["z-"]  # the default walls less the periodic faces
    m = started_model(sc)
    p0 = m.dem.read_sums()["momentum"]
    crossed = False
    for _ in range(sc.derived["end_steps"]):
        m.step()
        y = m.dem.arrays()["position"][0, 1] if _ % 50 == 0 else 1.0
        crossed |= y < 0.001
    st = m.dem.arrays()
    x, v = st["position"], st["velocity"]
    assert crossed, "pair A did not cross the y seam"
    assert np.all((x[:, :2] >= 0.0) & (x[:, :2] < L))
    # the collision happened (both reversed) and the two pairs agree
    assert v[0, 0] > 0.05 and v[1, 0] < -0.05
    np.testing.assert_allclose(v[:2], v[2:], rtol=0, atol=1e-9 * 0.5)
    shift = np.array([L / 2, -L / 2 + L, 0.0])  # B - A, modulo L
    dx = (x[2:] - x[:2] - shift + L / 2) % L - L / 2
    np.testing.assert_allclose(dx[:, :2], 0.0, atol=1e-15)
    # restitution of the normal relative velocity (0.2 m/s in, e_n 0.2 out)
    assert abs((v[0, 0] - v[1, 0]) / 0.2 - CONTACT["e_n"]) < 0.01
    p1 = m.dem.read_sums()["momentum"]
    assert np.all(np.abs(p1 - p0) < 1e-15)


def test_lists_wrap_along_the_cells_columns():
    box = np.array([0.0024, 0.004, 0.004])  # 3 x 6 x 6 binning cells: the columns run along x
    g = np.stack(np.meshgrid(np.arange(4), np.arange(6), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(5)
    pos = (g + 0.5) * 6e-4 + rng.uniform(-4e-5, 4e-5, g.shape)  # pitch 0.6 mm, within reach across seams
    pos[:, 2] += 1e-4  # clear of the floor
    sc = scene_from(dict(size=box.tolist(), periodic=["x", "y"], gravity=[0.0, 0.0, 0.0]),
                    dict(diameter=5e-4, density=2500.0, positions=pos.tolist()), CONTACT, dict(end=1e-4))
    m = started_model(sc)
    d = m.dem
    assert d.fast_axis.to_numpy().tolist() == [1, 0, 0] and d.grid_shape[0] == 3
    n = d.n[None]
    x, r, pid = d.x.to_numpy()[:n], d.radius.to_numpy()[:n], d.pid.to_numpy()[:n]
    dv = x[:, None] - x[None, :]
    dv[..., :2] -= box[:2] * np.round(dv[..., :2] / box[:2])  # nearest image along x and y
    dist = np.linalg.norm(dv, axis=2)
    reach = r[:, None] + r[None, :] + d.margin[None]
    own, pair_j = d.own_start.to_numpy(), d.pair_j.to_numpy()
    seams = 0
    for i in range(n):
        want = sorted((j for j in range(n) if pid[j] > pid[i] and dist[i, j] < reach[i, j]), key=lambda j: pid[j])
        assert list(pair_j[own[i]:own[i + 1]]) == want
        seams += sum(abs(x[i, 0] - x[j, 0]) > box[0] / 2 for j in want)
    assert seams > 20  # pairs across the x seam are listed


def test_periodic_poiseuille():
    rho, mu, g, H = 1000.0, 1.0, 1.0, 0.01
    ny = 16
    grid = Grid((4, ny, 4), (0.005, H, 0.005), periodic=("x",))
    flow = FlowSolver(grid, rho, mu, gravity=(g, 0.0, 0.0), walls=("y-", "y+", "z-", "z+"),
                      solver="mgpcg", tol=1e-10, free_slip=("z-", "z+"))
    flow.set_uniform()
    nu = mu / rho
    dt = 0.5 * flow_dt(grid, 0.02, rho, mu)["dt"]
    t_end = 12.0 * H * H / (np.pi ** 2 * nu)  # slowest mode decays by e^-12
    t = 0.0
    while t < t_end:
        flow.step(dt, t)
        t += dt
    u = grid.u.to_numpy()  # (nx + 1, ny, nz)
    y = (np.arange(ny) + 0.5) * H / ny
    exact = g * y * (H - y) / (2.0 * nu)
    err = np.abs(u[0, :, 0] - exact).max() / exact.max()
    print(f"periodic Poiseuille, {ny} cells: max error {err:.3e} of the peak {exact.max():.4g} m/s")
    assert err < 0.01
    # uniform along the periodic axis, face n = face 0, uniform across the free-slip z
    np.testing.assert_allclose(u, np.broadcast_to(u[:1, :, :1], u.shape), rtol=1e-9, atol=1e-12)
    assert np.abs(grid.v.to_numpy()).max() < 1e-9 * exact.max()
    assert np.abs(grid.w.to_numpy()).max() < 1e-9 * exact.max()


def _periodic_poisson(n, method):
    from dpib_taichi.physics.fluid.pressure import PressureSolver
    h = 1.0 / n
    s = PressureSolver((n, n, n), (h, h, h), bc={"z+": ("dirichlet", 0.0)}, method=method,
                       periodic=("x", "y"))
    k = 2.0 * np.pi
    c = (np.arange(n) + 0.5) * h
    f = np.arange(n + 1) * h
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    p = np.sin(k * X) * np.cos(k * Y) * np.cos(0.5 * np.pi * Z)
    a = lambda x: 1.0 + 0.5 * np.sin(k * x)  # noqa: E731
    b = -a(X) * (2 * k * k + 0.25 * np.pi ** 2) * p \
        + 0.5 * k * np.cos(k * X) * k * np.cos(k * X) * np.cos(k * Y) * np.cos(0.5 * np.pi * Z)
    s.a_x.from_numpy(np.broadcast_to(a(f)[:, None, None], (n + 1, n, n)).copy())
    s.a_y.from_numpy(np.broadcast_to(a(c)[:, None, None], (n, n + 1, n)).copy())
    s.a_z.from_numpy(np.broadcast_to(a(c)[:, None, None], (n, n, n + 1)).copy())
    s.b.from_numpy(b)
    s.p.fill(0.0)
    iters, res = s.solve(tol=1e-10, max_iter=2000)
    return s.p.to_numpy(), np.abs(s.p.to_numpy() - p).max(), iters


def test_periodic_poisson_second_order():
    errs, its = [], []
    for n in (16, 32, 64):
        pm, e, it = _periodic_poisson(n, "mgpcg")
        errs.append(e)
        its.append(it)
        if n == 16:
            pc, _, it_cg = _periodic_poisson(n, "cg")
            assert np.abs(pc - pm).max() < 1e-8 * np.abs(pm).max()
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"periodic Poisson: errors {errs}, orders {orders}, mgpcg iterations {its} (cg at 16^3: {it_cg})")
    assert np.all(np.abs(orders - 2.0) < 0.2)
    assert max(its) <= 1.5 * min(its)


def _fluid_scene(positions, velocities):
    fluid = dict(density=1.2, viscosity=1.8e-5, cells=[4, 4, 4])
    return scene_from(dict(size=[0.006, 0.006, 0.006], periodic=["x", "y"], gravity=[0.0, 0.0, 0.0]),
                      dict(diameter=5e-4, density=2500.0, positions=positions, velocities=velocities),
                      CONTACT, dict(end=1e-4), fluid=fluid)


def test_exchange_wraps_at_the_seams():
    rng = np.random.default_rng(4)
    h = 0.0015
    # beads near the x = 0 and y = 0 seams and one in the middle, none overlapping
    pos = np.array([[0.0002, 0.003, 0.003], [0.0058, 0.0045, 0.002], [0.003, 0.0001, 0.004],
                    [0.0059, 0.0059, 0.0015], [0.003, 0.003, 0.003]])
    vel = rng.normal(0.0, 0.1, pos.shape)
    m = started_model(_fluid_scene(pos.tolist(), vel.tolist()))
    grid, exch = m.gas.grid, m.gas.exchange
    volume = 5 * np.pi / 6 * (5e-4) ** 3
    solid = exch.solid.to_numpy()
    assert abs(solid.sum() * grid.cell_volume / volume - 1.0) < 1e-12
    # shifted by one cell along x: the field rolls by one cell
    shifted = pos.copy()
    shifted[:, 0] = (shifted[:, 0] + h) % 0.006
    m2 = started_model(_fluid_scene(shifted.tolist(), vel.tolist()))
    solid2 = m2.gas.exchange.solid.to_numpy()
    np.testing.assert_allclose(solid2, np.roll(solid, 1, axis=0), rtol=0, atol=1e-12 * solid.max())
    # drag against the gas source, with a gas velocity that varies across the seam
    grid, exch = m.gas.grid, m.gas.exchange
    for c, f in enumerate((grid.u, grid.v, grid.w)):
        a = rng.normal(0.0, 0.2, grid.face_shapes[c])
        if c < 2:  # face n is face 0
            idx = [slice(None)] * 3
            idx[c] = -1
            first = [slice(None)] * 3
            first[c] = 0
            a[tuple(idx)] = a[tuple(first)]
        else:
            a[:, :, 0] = 0.0  # the floor is a wall
        f.from_numpy(a)
    exch.couple()
    tot = exch.momentum_totals()
    scale = np.abs(tot["bead_drag"]).max()
    assert scale > 0.0
    np.testing.assert_allclose(tot["bead_drag"], -tot["gas_source"], rtol=0, atol=1e-12 * scale)
    for be in (grid.beta_x, grid.bv_x):
        arr = be.to_numpy()
        np.testing.assert_array_equal(arr[-1], arr[0])


def _gas_pressure_force(grid):
    """-sum_f eps_f (G p)_f V_c along x and y on the faces of a periodic axis (face n is face 0,
    counted once; eps_f the mean of the two cells beside f, as physics/fluid/flow.py has it)."""
    eps, p = grid.eps.to_numpy(), grid.p.to_numpy()
    out = []
    for axis in (0, 1):
        eps_f = 0.5 * (eps + np.roll(eps, 1, axis=axis))  # face i lies between cells i - 1 and i
        gp = (p - np.roll(p, 1, axis=axis)) / grid.h[axis]
        out.append(-(eps_f * gp) * grid.cell_volume)
    return out


def test_pressure_forces_of_gas_and_beads_cancel_along_periodic_axes():
    """Along a periodic axis the gas's pressure force and the beads' (F_p,a = -V_a (grad p)_a)
    add up to -sum_f (G p)_f V_c, which is zero over a period: to round-off (1e-12 of the
    summed magnitudes) after every flow step of a cloud of beads moving through the gas."""
    rng = np.random.default_rng(7)
    g = (np.arange(3) - 1.0) * 0.8e-3
    # a cloud across both seams (x = 0 and y = 0): the wrapped faces and stencils take part
    pos = np.array([[(0.0001 + a) % 0.006, (0.0059 + b) % 0.006, 0.0030 + c] for a in g for b in g for c in g])
    vel = rng.normal(0.0, 0.2, pos.shape)
    m = started_model(_fluid_scene(pos.tolist(), vel.tolist()))
    grid, exch = m.gas.grid, m.gas.exchange
    n = m.dem.n[None]
    checked = 0
    for s in range(4 * m.n_sub):
        m.step()
        if s % m.n_sub == 0:  # just after a flow step: f_press is from its p and eps
            gas = _gas_pressure_force(grid)
            fp = exch.f_press.to_numpy()[:n]
            for axis in (0, 1):
                scale = np.abs(fp[:, axis]).sum() + np.abs(gas[axis]).sum()
                assert np.abs(fp[:, axis]).sum() > 1e-11  # the beads feel a pressure gradient (1e-9 N here)
                assert abs(fp[:, axis].sum() + gas[axis].sum()) <= 1e-12 * scale, (s, axis)
            checked += 1
    assert checked == 4
