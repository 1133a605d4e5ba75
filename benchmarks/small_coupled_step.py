"""Launch-bound coupled steps: a small bed on a small grid, where a flow step is mostly kernel launches.

Scene: the U_mf test's preparation (tests/validation/test_minimum_fluidization.py): 0.5 mm glass,
a 6.4 x 6.4 mm box periodic in x and y, 4 x 4 x 18 cells, about 3,360 beads poured through an
upflow of 0.4 m/s; 10 DEM steps per collision, 13 DEM steps per flow step. After --warm flow
intervals (compilation excluded), in one process and in alternating blocks of --steps flow
intervals each (min and median over --blocks blocks; a ratio is new / baseline measured in the
same blocks):

    solve      PressureSolver.solve on this grid with whole_solve (one launch) against the
               per-kernel solve (whole_solve=False), the same problem (the flow step's last)
    exchange   the exchange of a flow step: roll_voidage + couple + gas_forces against the
               six single kernels (eps_old copy, voidage, interpolate, drag, spread,
               interpolate, drag_frozen)
    dem        the 13 substeps of a flow interval: DEM.advance(13) against 13 x DEM.step
    interval   Model.flow_step + DEM.advance(13), as Model.advance runs a flow interval

and a list of the launches of one flow step with their wall time per call.

    python benchmarks/small_coupled_step.py [--blocks 8] [--steps 20] [--warm 3] [--threads N]
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

SCENE = """
name = "umf_bed"
[domain]
size = [0.0064, 0.0064, 0.027]
periodic = ["x", "y"]
[particles]
diameter = 5e-4
diameter_std = 2e-5
density = 2500.0
fill_height = 0.009
seed = 5
[contact]
k_n = 100.0
e_n = 0.97
e_t = 0.33
friction = 0.1
[fluid]
density = 1.2
viscosity = 1.8e-5
cells = [4, 4, 18]
inflow_velocity = [[0.0, 0.4], [0.1, 0.4], [0.3, 0.0]]
[time]
end = 0.35
dem_steps_per_collision = 10
"""


def blocks(pairs, n_blocks, sync):
    """{name: [ms per call of each block]} for the (name, fn) pairs, interleaved block by block."""
    out = {name: [] for name, _ in pairs}
    for _ in range(n_blocks):
        for name, fn in pairs:
            t0 = time.perf_counter()
            fn()
            sync()
            out[name].append(1e3 * (time.perf_counter() - t0))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=8)
    ap.add_argument("--steps", type=int, default=20, help="flow intervals (or solves) per block")
    ap.add_argument("--warm", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    a = ap.parse_args(argv)
    from dpib_taichi import backend
    arch = backend.init("cpu", "f64", a.threads)
    import numpy as np
    import taichi as ti
    import taichi.lang.kernel_impl as kernel_impl

    from dpib_taichi.model import build
    from dpib_taichi.physics.fluid.pressure import PressureSolver
    from dpib_taichi.scene.load import load_scene
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "umf_bed.toml")
        open(path, "w").write(SCENE)
        scene = load_scene(path, [], place=True)
    m = build(scene)
    m.start()
    for _ in range(a.warm * m.n_sub):
        m.step()
    grid, flow, ex = m.gas
    dem, dt, k = m.dem, m.dt, m.n_sub
    sync = ti.sync
    n = a.steps

    # the pressure problem of the last flow step, in a second solver of each kind
    s0 = flow.pressure
    solvers = {}
    for whole in (True, False):
        s = PressureSolver(s0.shape, s0.spacing, bc={f: v for f, v in s0.bc.items() if v[0] == "dirichlet"},
                           method=s0.method, periodic=s0.periodic, whole_solve=whole)
        for name in ("a_x", "a_y", "a_z", "b"):
            getattr(s, name).copy_from(getattr(s0, name))
        solvers[whole] = s

    def solve(s):
        def run():
            for _ in range(n):
                s.p.fill(0.0)
                s.solve(tol=flow.tol, max_iter=flow.max_iter)
        return run

    def exchange_single():
        for _ in range(n):
            grid.eps_old.copy_from(grid.eps)
            ex.voidage()
            ex.interpolate()
            ex.drag()
            ex.spread()
            ex.interpolate()
            ex.drag_frozen()

    def exchange_fused():
        for _ in range(n):
            ex.roll_voidage()
            ex.couple()
            ex.gas_forces()

    def dem_single():
        for _ in range(n):
            for _ in range(k):
                dem.step(dt)

    def dem_fused():
        for _ in range(n):
            dem.advance(dt, k)

    def interval():
        for _ in range(n):
            m.flow_step()
            dem.advance(dt, k)

    for fn in (solve(solvers[True]), solve(solvers[False]), exchange_single, exchange_fused, dem_single,
               dem_fused):
        fn()  # compile
    sync()
    solvers[True].p.fill(0.0)
    it = solvers[True].solve(tol=flow.tol, max_iter=flow.max_iter)
    rows = []
    for label, pairs, per in (
            ("solve", [("per-kernel", solve(solvers[False])), ("whole", solve(solvers[True]))], n),
            ("exchange", [("single", exchange_single), ("fused", exchange_fused)], n),
            ("dem (13 steps)", [("step", dem_single), ("advance", dem_fused)], n),
            ("interval", [("flow_step + advance", interval)], n)):
        res = blocks(pairs, a.blocks, sync)
        stats = {name: (min(v) / per, statistics.median(v) / per) for name, v in res.items()}
        names = [p[0] for p in pairs]
        line = f"{label:15s} " + "  ".join(f"{nm} {stats[nm][0]:.3f} / {stats[nm][1]:.3f} ms" for nm in names)
        if len(names) == 2:
            b, x = stats[names[0]], stats[names[1]]
            line += f"  ratio {x[0] / b[0]:.2f} / {x[1] / b[1]:.2f}"
        rows.append(line)

    # the launches of one flow step
    tally = {}
    orig = kernel_impl.Kernel.__call__

    def timed(self, *args, **kw):
        t0 = time.perf_counter()
        r = orig(self, *args, **kw)
        c = tally.setdefault(self.func.__name__, [0, 0.0])
        c[0] += 1
        c[1] += time.perf_counter() - t0
        return r

    kernel_impl.Kernel.__call__ = timed
    try:
        for _ in range(n):
            m.flow_step()
    finally:
        kernel_impl.Kernel.__call__ = orig
    print(f"arch {arch}, threads {a.threads or os.cpu_count()}; {dem.n[None]} beads, grid {grid.shape}, "
          f"n_sub {k}; pressure solve {it[0]} MGPCG iterations from p = 0; {a.blocks} blocks of {n}, min / median per call")
    for line in rows:
        print(line)
    calls = sum(c[0] for c in tally.values()) / n
    print(f"launches per flow step: {calls:.0f}")
    for name, (cnt, sec) in sorted(tally.items(), key=lambda kv: -kv[1][1]):
        print(f"  {name:24s} {cnt / n:4.1f} x {1e6 * sec / cnt:7.1f} us")
    del np


if __name__ == "__main__":
    main()
