"""Small grids' pressure solve: every level on one thread in one launch, against parallel fine levels.

    python benchmarks/small_grid_solve.py [--threads 2] [--blocks 7] [16x16x16 20x20x20 ...]
    python benchmarks/small_grid_solve.py --crater [--blocks 8] [--scene scenes/crater.toml] [--skip 90]

Grid mode: per grid, an MGPCG solve of div(a grad p) = b (tol 1e-8, Neumann walls and a
Dirichlet top as in the crater scene, a = 1e-4 (0.5 + U(0, 1)) per face, b standard normal,
3 mm cells) by PressureSolvers that differ only in ``serial_below``: 4096 (the threshold before
session 11: levels of 4096 cells or more run parallel loops, launch by launch), 32768 (the
CPU default since) and 10^9 (every level serial, so the whole solve is one launch). All are
built in one process and timed in interleaved blocks of 5 solves from p = 0; min and median
ms per solve, the iteration counts, and p's largest difference from the all-serial solve
(the parallel reductions add in another order: round-off).

Crater mode: two models of --scene (default scenes/crater.toml: 47,296 beads, 16^3 cells, the
intruder) side by side, one built with serial_below 4096 and one with the default, each stepped
--skip steps past its start (default 90), then timed in interleaved blocks of 45 coupled steps
(5 flow steps). The crater needs its bed in the bed cache (run `dpib run scenes/crater.toml`
once, or `dpib prepare`); scenes/crater_bed.toml (the bed's preparation: fill, fluidise,
settle) places its own beads.
"""
import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

VARIANTS = (("4096", 4096), ("32768", 32768), ("all serial", 10 ** 9))


def grid_mode(a, shapes):
    import taichi as ti
    from dpib_taichi.physics.fluid.pressure import PressureSolver
    rng = np.random.default_rng(0)
    for shape in shapes:
        nx, ny, nz = shape
        coeffs = [1e-4 * (0.5 + rng.random(s)) for s in ((nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1))]
        b = rng.standard_normal(shape)
        solvers = {}
        for name, sb in VARIANTS:
            s = PressureSolver(shape, (3e-3,) * 3, bc={"z+": ("dirichlet", 0.0)}, method="mgpcg", serial_below=sb)
            for f, c in zip((s.a_x, s.a_y, s.a_z), coeffs):
                f.from_numpy(c)
            s.b.from_numpy(b)
            s.p.fill(0.0)
            s.solve(1e-8, 500)  # compile
            solvers[name] = s
        times = {k: [] for k in solvers}
        out = {}
        for _ in range(a.blocks):
            for name, s in solvers.items():
                t0 = time.perf_counter()
                for _ in range(5):
                    s.p.fill(0.0)
                    it, _rel = s.solve(1e-8, 500)
                ti.sync()
                times[name].append(1e3 * (time.perf_counter() - t0) / 5)
                out[name] = (it, s.p.to_numpy(), s._whole)
        ref = out["all serial"][1]
        base = sorted(times["4096"])
        print(f"{nx} x {ny} x {nz} ({nx * ny * nz} cells):")
        for name, _ in VARIANTS:
            t = sorted(times[name])
            d = np.abs(out[name][1] - ref).max() / np.abs(ref).max()
            print(f"  serial_below {name:10s} whole solve {str(out[name][2]):5s} min {t[0]:7.2f}  median "
                  f"{t[len(t) // 2]:7.2f} ms  ({out[name][0]} it; ratio to 4096 min {t[0] / base[0]:.2f}, median "
                  f"{t[len(t) // 2] / base[len(t) // 2]:.2f}; p - p_serial {d:.1e})", flush=True)


def crater_mode(a):
    import taichi as ti
    import dpib_taichi.physics.fluid.pressure as P
    from dpib_taichi.model import build
    from dpib_taichi.scene.load import load_scene
    models = {}
    default = P.SERIAL_BELOW
    for name, sb in (("4096", 4096), ("default", default)):
        P.SERIAL_BELOW = sb  # read when the flow solver builds its PressureSolver
        m = build(load_scene(a.scene))
        m.start()
        for _ in range(a.skip):
            m.step()
        models[name] = m
    P.SERIAL_BELOW = default
    ti.sync()
    times = {k: [] for k in models}
    for _ in range(a.blocks):
        for name, m in models.items():
            t0 = time.perf_counter()
            for _ in range(45):
                m.step()
            ti.sync()
            times[name].append(1e3 * (time.perf_counter() - t0) / 45)
    print(f"{a.scene} from step {a.skip}, {a.blocks} blocks of 45 coupled steps each (whole solve: "
          f"{models['4096'].gas[1].pressure._whole}, {models['default'].gas[1].pressure._whole}):")
    base = sorted(times["4096"])
    for name, t in times.items():
        t = sorted(t)
        k = len(t) // 2
        print(f"  serial_below {name:8s} min {t[0]:.2f}  median {t[k]:.2f} ms/step  (ratio min "
              f"{t[0] / base[0]:.3f}, median {t[k] / base[k]:.3f})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("shapes", nargs="*", default=["16x16x16", "16x16x24", "32x32x32", "30x30x60"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--blocks", type=int, default=7)
    ap.add_argument("--crater", action="store_true")
    ap.add_argument("--scene", default=os.path.join(ROOT, "scenes", "crater.toml"))
    ap.add_argument("--skip", type=int, default=90)
    a = ap.parse_args(argv)
    from dpib_taichi import backend
    backend.init("cpu", "f64", a.threads)
    if a.crater:
        crater_mode(a)
    else:
        grid_mode(a, [tuple(int(v) for v in s.split("x")) for s in a.shapes])


if __name__ == "__main__":
    main()
