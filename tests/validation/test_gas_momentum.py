"""The gas momentum equation is conservative: gas plus beads balance to round-off.

References:
- Momentum budget (Newton's second law for the whole system): a box periodic in x and y with
  walls at z- and z+ only (free-slip, and no-slip; the beads stay clear of them, so no contact
  force acts between beads and walls), gravity g = (0.7, -0.4, -9.81) m/s^2, 64 loose beads
  moving at random (0.2 m/s) through gas that starts at u = (0.3, -0.2, 0) m/s, 40 flow steps.
  The change of the total momentum (beads, with the half kick velocity Verlet owes them, plus
  the gas's sum_f rho eps_u,f q_f V_c, FlowSolver.momentum) equals the impulse of gravity, sum of
  M_beads g dt over the DEM steps plus rho g sum_c eps_c V_c dt_f over the flow steps, plus the
  walls' impulse sum of FlowSolver.wall_force() dt_f over the flow steps: along z the pressure
  on the walls (the gas's hydrostatic head, the beads' share in the half cells beside the
  walls), the weight of the gas in those half cells and the momentum flux through the outer
  control-volume faces; along x and y the walls' shear (zero when free-slip, so along a
  periodic axis of the free-slip box nothing but gravity acts). Tolerance: 1e-12 of the summed
  magnitudes sum_a m_a |v_a| + sum_f rho eps_f |q_f| V_c + |gravity's impulse| + sum dt_f
  |F_wall| (round-off of some 10^3 terms over 40 steps; the advective-form scheme this replaced
  misses x and y by 4e-5 here, and the budget without the walls' impulse misses z by 1e-2,
  and x and y by 1e-3 with no-slip walls).
- Free-stream preservation: a uniform flow through a fixed voidage field that varies only
  transversally to it (eps(y, z) for a flow along x, eps(z) for a flow along x and y), no drag,
  no gravity: the flow stays uniform to round-off (1e-13 of U) over 20 steps, because the
  momentum fluxes are advected by the face fluxes of the continuity equation. And with the
  voidage changing in time (eps_u, eps_old, eps all different, varying along x, y and z): u^n = U
  uniform satisfied the previous step's continuity, (eps_old - eps_u)/dt + D(eps_old,f U) = 0,
  which fixes eps_u = eps_old + dt D(eps_old,f U); one predictor step then gives u* = U to 1e-13
  of U. This tells the time-level pairing apart: the derivative must join eps_u and eps_old (the
  two voidages that continuity joins); swapping them, or pairing eps with eps_old, misses U by
  about U |eps_old - eps_u|/eps, here 0.14 to 0.25 of U.
- The run file: /series/gas_momentum and /series/gas_wall_force of a run of the same box (free-slip)
  hold the gas's momentum (N s) and the walls' force of the last flow step (N) per axis at every
  series row, the last row equal (1e-12) to FlowSolver.momentum() and .wall_force() of the model
  advanced to the same step in this process; the walls' force is 0 at the row before the first
  flow step.
"""
import warnings

import h5py
import numpy as np
import pytest

from dpib_taichi import cli
from dpib_taichi.physics.fluid.flow import FlowSolver
from dpib_taichi.physics.fluid.grid import Grid
from dpib_taichi.scene import toml_text
from tests.support import scene_from, started_model

RHO = 1.2
GRAVITY = [0.7, -0.4, -9.81]
GAS0 = (0.3, -0.2)
BOX = [0.0064, 0.0064, 0.0128]


def periodic_box(end=1.0, output=None, side_walls="free-slip"):
    """The budget's scene as a dict: 64 beads in a loose cube, periodic x and y, z walls."""
    rng = np.random.default_rng(1)
    g = (np.arange(4) - 1.5) * 0.7e-3
    pos = np.array([[0.0032 + x, 0.0032 + y, 0.0064 + z] for x in g for y in g for z in g])
    vel = rng.normal(0.0, 0.2, size=pos.shape)
    data = dict(name="budget",
                domain=dict(size=BOX, walls=["z-", "z+"], periodic=["x", "y"], gravity=GRAVITY),
                particles=dict(diameter=5e-4, density=2500.0, positions=pos.tolist(), velocities=vel.tolist()),
                contact=dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.1), time=dict(end=end),
                fluid=dict(density=RHO, viscosity=1.8e-5, cells=[4, 4, 8], tolerance=1e-10,
                           side_walls=side_walls))
    if output:
        data["output"] = output
    return data


def _scene(data):
    return scene_from(data["domain"], data["particles"], data["contact"], data["time"],
                      output=data.get("output"), fluid=data["fluid"], name=data["name"])


def _beads(m):
    """sum_a m_a v_a + (dt/2) sum_a f_ext,a (the half kick of the gas force velocity Verlet still
    owes at a step end), and sum_a m_a |v_a|, per axis."""
    n = m.dem.n[None]
    mass = m.dem.mass.to_numpy()[:n, None]
    v = m.dem.v.to_numpy()[:n]
    return (mass * v).sum(0) + 0.5 * m.dt * m.dem.f_ext.to_numpy()[:n].sum(0), (mass * np.abs(v)).sum(0)


def _gas_magnitude(m):
    """sum_f rho eps_u,f |q_f| V_c per axis over the faces with a momentum equation (x and y
    periodic: every face once; z: the interior faces)."""
    g = m.gas.grid
    e = g.eps_u.to_numpy()
    ex = 0.5 * (e + np.roll(e, 1, axis=0))
    ey = 0.5 * (e + np.roll(e, 1, axis=1))
    ez = 0.5 * (e[:, :, 1:] + e[:, :, :-1])
    return RHO * g.cell_volume * np.array([(ex * np.abs(g.u.to_numpy()[:-1])).sum(),
                                           (ey * np.abs(g.v.to_numpy()[:, :-1])).sum(),
                                           (ez * np.abs(g.w.to_numpy()[:, :, 1:-1])).sum()])


@pytest.mark.parametrize("side_walls", ["free-slip", "no-slip"])
def test_total_momentum_balances_gravity_to_round_off(side_walls):
    m = started_model(_scene(periodic_box(side_walls=side_walls)))
    grid, flow = m.gas.grid, m.gas.flow
    grid.u.fill(GAS0[0])
    grid.v.fill(GAS0[1])
    g = np.array(GRAVITY)
    n = m.dem.n[None]
    mass = float(m.dem.mass.to_numpy()[:n].sum())
    pb, _ = _beads(m)
    p0 = pb + flow.momentum()
    impulse = np.zeros(3)
    wall, wall_abs = np.zeros(3), np.zeros(3)
    flow_steps = 40
    for _ in range(flow_steps):
        for sub in range(m.n_sub):
            m.step()
            if sub == 0:  # the flow step just taken: its gravity on the gas, eps of this step
                dt_f = m.n_sub * m.dt
                impulse += dt_f * RHO * grid.cell_volume * grid.eps.to_numpy().sum() * g
                f_wall = flow.wall_force()
                wall += dt_f * f_wall
                wall_abs += dt_f * np.abs(f_wall)
            impulse += m.dt * mass * g
    pb, sb = _beads(m)
    pg = flow.momentum()
    x = m.dem.x.to_numpy()[:n, 2]
    assert x.min() > 0.0015 and x.max() < BOX[2] - 0.0015, "the beads touched a wall"
    assert m.gas.exchange.clamped() == 0
    scale = sb + _gas_magnitude(m) + np.abs(impulse) + wall_abs
    err = (pb + pg - p0 - impulse - wall) / scale
    without = (pb + pg - p0 - impulse) / scale
    print(f"\n{side_walls} z walls, {flow_steps} flow steps of {m.n_sub} DEM steps: change - gravity's "
          f"impulse - the walls' impulse, relative to the summed magnitudes: {err} (without the walls' "
          f"impulse {without}); gas momentum {pg} N s, gravity's impulse {impulse} N s, the walls' "
          f"{wall} N s")
    assert np.all(np.abs(impulse) > 1e-3 * scale)  # gravity's impulse is not negligible
    assert abs(without[2]) > 1e-3  # the walls' impulse along z is not negligible either
    if side_walls == "no-slip":
        assert np.all(np.abs(without[:2]) > 1e-4)  # nor their shear
    else:
        assert np.all(wall[:2] == 0.0)  # free-slip: no shear, exactly
    assert np.all(np.abs(err) < 1e-12), err


@pytest.fixture(scope="module")
def free_grid():
    grid = Grid((4, 6, 5), (0.004, 0.006, 0.005), periodic=("x", "y"))
    flow = FlowSolver(grid, RHO, 1.8e-5, gravity=(0.0, 0.0, 0.0), walls=("z-", "z+"), free_slip=True,
                      tol=1e-12)
    return grid, flow


@pytest.mark.parametrize("velocity, depends_on", [((0.4, 0.0, 0.0), "yz"), ((0.4, -0.3, 0.0), "z")])
def test_free_stream_through_a_transverse_voidage_gradient(free_grid, velocity, depends_on):
    grid, flow = free_grid
    nx, ny, nz = grid.shape
    j, k = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
    eps = 0.45 + 0.5 * (k / (nz - 1)) ** 2 + (0.04 * np.sin(2 * np.pi * j / ny) if "y" in depends_on else 0.0)
    eps = np.broadcast_to(eps, (nx, ny, nz)).copy()
    flow.set_uniform(velocity, eps=1.0)
    for f in (grid.eps, grid.eps_old, grid.eps_u):
        f.from_numpy(eps)
    for f in (grid.beta_x, grid.beta_y, grid.beta_z, grid.bv_x, grid.bv_y, grid.bv_z):
        f.fill(0.0)
    dt = 2e-4
    for s in range(20):
        flow.step(dt, s * dt)
    dev = max(np.abs(q.to_numpy() - velocity[c]).max() for c, q in enumerate((grid.u, grid.v)))
    w = np.abs(grid.w.to_numpy()).max()
    print(f"\nuniform {velocity} m/s through eps({depends_on}) in [{eps.min():.2f}, {eps.max():.2f}]: "
          f"max |u - U| = {dev:.1e}, max |w| = {w:.1e} m/s after 20 steps")
    assert dev < 1e-13 * 0.4 and w < 1e-13 * 0.4


@pytest.mark.parametrize("velocity", [(0.4, 0.0, 0.0), (0.4, -0.3, 0.0)])
def test_free_stream_through_a_voidage_changing_in_time(free_grid, velocity):
    grid, flow = free_grid
    nx, ny, nz = grid.shape
    hx, hy, _ = grid.h
    rng = np.random.default_rng(3)
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    e_old = (0.6 + 0.15 * np.sin(2 * np.pi * (i + 0.3) / nx) + 0.1 * np.cos(2 * np.pi * j / ny)
             + 0.1 * k / (nz - 1))
    dt = 1e-3
    # the previous step's continuity with u^n = U: eps_u = eps_old + dt D(eps_old,f U), the face
    # eps the mean of the two cells (periodic x and y: across the seam too); w = 0 at the z walls
    fx = 0.5 * (e_old + np.roll(e_old, 1, axis=0)) * velocity[0]
    fy = 0.5 * (e_old + np.roll(e_old, 1, axis=1)) * velocity[1]
    div = (np.roll(fx, -1, axis=0) - fx) / hx + (np.roll(fy, -1, axis=1) - fy) / hy
    e_u = e_old + dt * div
    e_new = e_old + 0.05 * rng.uniform(-1.0, 1.0, e_old.shape)
    flow.set_uniform(velocity, eps=1.0)
    grid.eps_u.from_numpy(e_u)
    grid.eps_old.from_numpy(e_old)
    grid.eps.from_numpy(e_new)
    grid.p.fill(0.0)
    for f in (grid.beta_x, grid.beta_y, grid.beta_z, grid.bv_x, grid.bv_y, grid.bv_z):
        f.fill(0.0)
    flow.predict(dt)
    dev = max(np.abs(q.to_numpy() - velocity[c]).max() for c, q in enumerate((grid.u_star, grid.v_star)))
    w = np.abs(grid.w_star.to_numpy()).max()
    print(f"\nuniform {velocity} m/s, eps_old in [{e_old.min():.2f}, {e_old.max():.2f}], max |eps_old - eps_u| = "
          f"{np.abs(e_old - e_u).max():.1e}, max |eps - eps_old| = {np.abs(e_new - e_old).max():.1e}: "
          f"after one predictor step max |u* - U| = {dev:.1e}, max |w*| = {w:.1e} m/s")
    assert np.abs(e_old - e_u).max() > 1e-2 and np.abs(e_new - e_old).max() > 1e-2  # all three differ
    assert dev < 1e-13 * 0.4 and w < 1e-13 * 0.4


def test_gas_momentum_series_in_the_run_file(tmp_path):
    data = periodic_box(end=0.003, output=dict(series_interval=0.001, snapshot_interval=0.003))
    scene = tmp_path / "budget.toml"
    scene.write_text(toml_text.dumps(data))
    out = tmp_path / "run"
    assert cli.main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    with h5py.File(out / "run.h5", "r") as f:
        steps = np.asarray(f["series/step"])
        pg = np.asarray(f["series/gas_momentum"])
        fw = np.asarray(f["series/gas_wall_force"])
    assert pg.shape == fw.shape == (len(steps), 3) and pg.dtype == fw.dtype == np.float64
    m = started_model(_scene(data))
    for _ in range(int(steps[-1])):
        m.step()
    ref = m.gas.flow.momentum()
    ref_w = m.gas.flow.wall_force()
    print(f"\n/series/gas_momentum at step {steps[-1]}: {pg[-1]} N s; in process {ref}\n"
          f"/series/gas_wall_force: {fw[-1]} N; in process {ref_w}")
    assert np.abs(pg[-1]).max() > 0.0 and abs(fw[-1, 2]) > 0.0
    assert steps[0] == 0 and np.all(fw[0] == 0.0)  # no flow step yet
    assert np.allclose(pg[-1], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert np.allclose(fw[-1], ref_w, rtol=1e-12, atol=1e-12 * np.abs(ref_w).max())


def test_a_changed_flow_step_with_moving_voidage_warns(free_grid):
    """The free stream's exactness assumes a constant flow step (flow.py docstring): predict
    warns when dt changes while eps_u != eps_old, and not while eps is steady."""
    grid, flow = free_grid
    nx, ny, nz = grid.shape
    k = np.arange(nz)
    eps = np.broadcast_to(0.6 + 0.02 * k, (nx, ny, nz)).copy()
    flow.set_uniform((0.4, 0.0, 0.0), eps=0.7)
    for f in (grid.beta_x, grid.beta_y, grid.beta_z, grid.bv_x, grid.bv_y, grid.bv_z):
        f.fill(0.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        flow.step(1e-4)
        flow.step(2e-4)  # eps steady: no warning
        assert not caught
        grid.eps.from_numpy(eps - eps.mean() + 0.7)  # the voidage moves, its mean kept (closed in z)
        flow.step(2e-4)  # eps_u = 0.7 = eps_old: no warning
        assert not caught
        grid.eps_old.copy_from(grid.eps)
        flow.step(1e-4)  # eps_u (0.7) != eps_old, dt halved: warns
    assert len(caught) == 1 and "differs from the previous flow step" in str(caught[0].message)
