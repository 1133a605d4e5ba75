"""Total momentum of gas plus beads in a box that exerts no force along x and y: how far it drifts.

    python -m benchmarks.momentum_budget [--beads 64] [--flow-steps 40] [--threads 1] [--gas-speed 0]
                                         [--cells 4 4 8] [--flow-dt-max S] [--out DIR]

The box (6.4 x 6.4 x 12.8 mm, 4 x 4 x 8 cells by default) is periodic in x and y, with walls only at z- and
z+ and free-slip gas there; no gravity. Nothing outside acts along x or y: the walls push along
z only (the beads stay clear of them), so the x and y components of

    P = sum_beads m_a v_a + rho V_c sum_f eps_u,f q_f   (u on the x-faces, v on the y-faces)

are constants of the model (the gas's part is FlowSolver.momentum(), the sum its momentum
equation conserves: eps_u,f is the face mean of the voidage the time derivative counts u with,
physics/fluid/flow.py; a periodic axis's face n is face 0, counted once). The beads
start as a loose cloud in the middle with random velocities (0.2 m/s), the gas at rest or, with
--gas-speed U, at u = U along x. P is taken at the end of each flow step's DEM substeps (the
beads' part with the half kick velocity Verlet owes them: bead_momentum), and its change is
printed against two scales: sum_a m_a |v_a| at the start and the gas's own momentum |P_gas|.

The drag exchanged is exact (test_coupled_momentum), and so are the pressure forces along a
periodic axis: the beads' -V_a (grad p)_a and the gas's -eps_f (G p)_f V_c add up to
-sum_f (G p)_f V_c = 0 over a period (coupling/exchange.py, "Pressure"; the last two columns
print both). The gas's momentum equation is in conservative form (face fluxes that cancel
between neighbouring control volumes), so what is left is round-off.

Writes the table into the results page DIR/momentum.md.
"""
import argparse

import numpy as np

from benchmarks import harness


def face_eps(eps, axis):
    """eps_f on the faces normal to a periodic axis, face i between cells i - 1 and i (wrapped)."""
    return 0.5 * (eps + np.roll(eps, 1, axis=axis))


def gas_momentum(flow):
    """The gas's momentum along x and y (N s): FlowSolver.momentum()."""
    return flow.momentum()[:2]


def pressure_forces(grid, exch, n):
    """Along x and y: the gas's pressure force -sum_f eps_f (G p)_f V_c and the beads'
    sum_a -V_a (grad p)_a (N); in a box periodic along the axis their sum is zero in the
    continuous model (the pressure's gradient integrates to zero over a period)."""
    eps, p = grid.eps.to_numpy(), grid.p.to_numpy()
    gas = []
    for axis in (0, 1):
        gp = (p - np.roll(p, 1, axis=axis)) / grid.h[axis]
        gas.append(-(face_eps(eps, axis) * gp).sum() * grid.cell_volume)
    return np.array(gas), exch.f_press.to_numpy()[:n, :2].sum(axis=0)


def bead_momentum(dem, dt):
    """sum_a m_a v_a + (dt/2) sum_a f_ext,a along x and y (N s): the beads' momentum with the half
    kick of the gas force that velocity Verlet still owes them (at a step's end the gas force
    of the current flow step has been given for the step's second half only). With it the
    exchange balances at every step end: over a flow step the beads take
    (dt/2) F_old + (n_sub - 1/2) dt F_new of the gas forces, the gas gives n_sub dt F_new."""
    n = dem.n[None]
    p = (dem.mass.to_numpy()[:n, None] * dem.v.to_numpy()[:n]).sum(axis=0)
    return (p + 0.5 * dt * dem.f_ext.to_numpy()[:n].sum(axis=0))[:2]


def main(argv=None):
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beads", type=int, default=64, help="beads in the cloud (a cube number: 8, 27, 64, ...)")
    ap.add_argument("--flow-steps", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--gas-speed", type=float, default=0.0, help="initial gas velocity along x, m/s")
    ap.add_argument("--cells", type=int, nargs=3, default=[4, 4, 8], help="grid cells (nx, ny, nz)")
    ap.add_argument("--flow-dt-max", type=float, default=None, help="time.flow_dt_max, s (default: the scene's)")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    arch = harness.init("cpu", "f64", a.threads)
    machine = harness.machine_line(arch, a.threads, "f64")
    from dpib_taichi import model as model_mod
    from dpib_taichi.validation import scene_from

    k = round(a.beads ** (1.0 / 3.0))
    if k ** 3 != a.beads:
        raise SystemExit(f"--beads {a.beads}: need a cube number (8, 27, 64, 125, ...)")
    rng = np.random.default_rng(1)
    g = (np.arange(k) - (k - 1) / 2) * 0.7e-3
    pos = np.array([[0.0032 + x, 0.0032 + y, 0.0064 + z] for x in g for y in g for z in g])
    vel = rng.normal(0.0, 0.2, size=pos.shape)
    rho = 1.2
    sc = scene_from(dict(name="test",
                         domain=dict(size=[0.0064, 0.0064, 0.0128], walls=["z-", "z+"], periodic=["x", "y"],
                                     gravity=[0.0, 0.0, 0.0]),
                         particles=dict(diameter=5e-4, density=2500.0, positions=pos.tolist(),
                                        velocities=vel.tolist()),
                         contact=dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.1),
                         time=dict(end=1.0, **({"flow_dt_max": a.flow_dt_max} if a.flow_dt_max else {})),
                         fluid=dict(density=rho, viscosity=1.8e-5, cells=list(a.cells), tolerance=1e-10,
                                    side_walls="free-slip")))
    m = model_mod.build(sc, reuse=True)
    m.start()
    grid, exch = m.gas.grid, m.gas.exchange
    if a.gas_speed:
        grid.u.fill(a.gas_speed)
    n = m.dem.n[None]
    scale_beads = float((m.dem.mass.to_numpy()[:n] * np.linalg.norm(m.dem.v.to_numpy()[:n], axis=1)).sum())
    print(f"{n} beads, flow step {m.n_sub} DEM steps of {m.dt:.3e} s; sum m|v| = {scale_beads:.3e} N s")
    rows, p0 = [], None
    for s in range(a.flow_steps):
        for sub in range(m.n_sub):
            m.step()
            if sub == m.n_sub - 1:  # the end of the flow step's substeps
                pg, pb = gas_momentum(m.gas.flow), bead_momentum(m.dem, m.dt)
                tot = pg + pb
                if p0 is None:
                    p0 = tot
                fg, fb = pressure_forces(grid, exch, n)
                rows.append((s, tot - p0, pg, pb, fg, fb))
    zmin = m.dem.x.to_numpy()[:n, 2].min() - m.dem.radius.to_numpy()[:n].max()
    zmax = m.dem.x.to_numpy()[:n, 2].max() + m.dem.radius.to_numpy()[:n].max()
    clear = zmin > 0 and zmax < 0.0128
    print(f"beads span z in [{zmin * 1e3:.2f}, {zmax * 1e3:.2f}] mm of [0, 12.8] (clear of the walls: "
          f"{'yes' if clear else 'NO'})")
    table = []
    for s, d, pg, _pb, fg, fb in rows:
        if s in (1, 2, 5, 10, 20) or s == rows[-1][0]:
            table.append([s, f"{d[0]:.3e}", f"{d[1]:.3e}", f"{np.linalg.norm(d) / scale_beads:.2e}",
                          f"{np.linalg.norm(d) / max(np.linalg.norm(pg), 1e-300):.2e}", f"{fg[0] + fb[0]:.3e}",
                          f"{fb[0]:.3e}"])
    text = harness.markdown_table(["flow step", "drift P_x, N s", "drift P_y, N s", "|drift| / sum m|v|",
                                   "|drift| / |P_gas|", "pressure forces, gas + beads, x (N)",
                                   "the beads' alone, x (N)"], table)
    print(text)
    body = (f"{n} beads (0.2 m/s random velocities) in a 6.4 x 6.4 x 12.8 mm box periodic in x and y, "
            f"free-slip walls at z- and z+ only, no gravity, {' x '.join(map(str, a.cells))} cells, gas "
            f"{'at rest' if not a.gas_speed else f'at {a.gas_speed:g} m/s along x'}; a flow step is "
            f"{m.n_sub} DEM steps of {m.dt:.3e} s. Total x and y momentum of beads (with the half kick "
            f"velocity Verlet owes them) plus gas, at the end of each flow step, against its first value; "
            f"scale: sum m|v| of the beads = {scale_beads:.3e} N s. Beads clear of the walls throughout: "
            f"{'yes' if clear else 'no'}. The pressure forces of gas and beads cancel along the periodic "
            "axes to round-off, and the gas's momentum equation is in conservative form (its face fluxes "
            "cancel between neighbouring control volumes): the drift left is round-off.\n\n" + text)
    path = harness.write_section("momentum", "Gas + beads momentum in a periodic box", body,
                                 harness.command("momentum_budget", argv), machine, "Momentum budget",
                                 out=a.out)
    print("wrote", path)


if __name__ == "__main__":
    main()
