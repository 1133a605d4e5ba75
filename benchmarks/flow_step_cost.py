"""The gas flow step's cost against a baseline version of the code, measured in the same run.

What is timed: FlowSolver.predict (the momentum predictor), FlowSolver.project (assembly, the
pressure solve, the correction) and their sum, the flow step, on two grids:

    crater  16 x 16 x 16 cells in a 48 mm box (scenes/crater.toml): walls on five faces, open top
    paper   30 x 30 x 60 cells in a 6 x 6 x 12 cm box (scenes/paper/impact.toml): air entering
            through z- at 0.1 m/s, walls on the sides, open top

Each grid carries a bed in its lower 40%: eps = 0.4 +- 0.03 (random, fixed seed) with eps_old
1% off eps and a drag coefficient beta = 2e4 kg/(m^3 s) on the bed's faces (bv = 0); above it
eps = 1 and no drag; gravity on, tolerance 1e-8, MGPCG. The gas starts with random face
velocities (+-0.05 m/s), and --warm flow steps run untimed first (Taichi compiles there), so the
timed steps solve a developed pressure problem.

The same child script runs against this checkout (or the revision --this) and against a
baseline: the package ``dpib_taichi`` of the git revision --baseline, exported with ``git archive`` (harness.export_revision) into a temporary
folder and put first on PYTHONPATH. Rounds alternate (this, baseline, this, ...) so that a change
of the machine's load hits both; each figure is the median over the rounds of the mean ms per step
of a round. Ratio: this checkout / baseline.

Writes the section "Flow step against a baseline" of benchmarks/results/coupled_step.md.

    python -m benchmarks.flow_step_cost --baseline REV [--this REV] [--grids crater paper] [--steps 20]
        [--warm 5] [--rounds 3] [--threads N] [--out DIR]
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

GRIDS = {
    "crater": dict(cells=(16, 16, 16), size=(0.048, 0.048, 0.048), inflow=None),
    "paper": dict(cells=(30, 30, 60), size=(0.06, 0.06, 0.12), inflow=0.1),
}
PARTS = ("predict", "project", "flow step")


def child(grid_name: str, steps: int, warm: int, threads):
    """Time one grid with the dpib_taichi first on sys.path; print one JSON line of ms per step."""
    import time

    import numpy as np

    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from dpib_taichi import backend
    backend.init("cpu", "f64", threads=threads)
    import taichi as ti

    from dpib_taichi.physics.fluid.flow import FlowSolver
    from dpib_taichi.physics.fluid.grid import Grid

    spec = GRIDS[grid_name]
    grid = Grid(spec["cells"], spec["size"])
    flow = FlowSolver(grid, 1.2, 1.8e-5, gravity=(0.0, 0.0, -9.81), inflow=spec["inflow"], tol=1e-8)
    rng = np.random.default_rng(7)
    nx, ny, nz = grid.shape
    bed = np.zeros((nx, ny, nz), bool)
    bed[:, :, : int(0.4 * nz)] = True
    eps = np.where(bed, 0.4 + 0.03 * rng.uniform(-1.0, 1.0, bed.shape), 1.0)
    eps_old = np.where(bed, eps * (1.0 + 0.01 * rng.uniform(-1.0, 1.0, bed.shape)), 1.0)
    grid.eps.from_numpy(eps)
    grid.eps_old.from_numpy(eps_old)
    if hasattr(grid, "eps_u"):
        grid.eps_u.from_numpy(eps_old)
    for c, (q, beta, bv) in enumerate(((grid.u, grid.beta_x, grid.bv_x), (grid.v, grid.beta_y, grid.bv_y),
                                       (grid.w, grid.beta_z, grid.bv_z))):
        shape = grid.face_shapes[c]
        q.from_numpy(0.05 * rng.uniform(-1.0, 1.0, shape))
        z = (np.arange(shape[2])[None, None, :] + (0.0 if c == 2 else 0.5)) * grid.h[2]  # face heights
        beta.from_numpy(np.broadcast_to(np.where(z < 0.4 * spec["size"][2], 2e4, 0.0), shape).copy())
        bv.fill(0.0)
    dt = 1e-4
    t = 0.0
    for _ in range(warm):
        flow.step(dt, t)
        t += dt
    ti.sync()
    spent = {"predict": 0.0, "project": 0.0}
    iters = 0
    for _ in range(steps):
        t0 = time.perf_counter()
        flow.predict(dt, t)
        ti.sync()
        t1 = time.perf_counter()
        it, _ = flow.project(dt, t)
        ti.sync()
        t2 = time.perf_counter()
        spent["predict"] += t1 - t0
        spent["project"] += t2 - t1
        iters += int(it)
        t += dt
    ms = {k: 1e3 * v / steps for k, v in spent.items()}
    ms["flow step"] = ms["predict"] + ms["project"]
    ms["iterations"] = iters / steps
    print("RESULT " + json.dumps(ms), flush=True)


def _run_child(root: str, grid_name: str, args) -> dict:
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""),
               TI_SKIP_VERSION_CHECK="ON")
    cmd = [sys.executable, os.path.abspath(__file__), "--child", grid_name, "--steps", str(args.steps),
           "--warm", str(args.warm)] + (["--threads", str(args.threads)] if args.threads else [])
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if out.returncode or line is None:
        raise SystemExit(f"flow_step_cost: the child for {grid_name} in {root} failed:\n{out.stderr[-3000:]}")
    return json.loads(line[len("RESULT "):])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="git revision to compare against (required)")
    ap.add_argument("--this", default=None,
                    help="git revision to measure instead of this checkout (both exported the same way)")
    ap.add_argument("--grids", nargs="+", default=list(GRIDS), choices=list(GRIDS))
    ap.add_argument("--steps", type=int, default=20, help="timed flow steps per round")
    ap.add_argument("--warm", type=int, default=5, help="untimed flow steps first")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args.child, args.steps, args.warm, args.threads)

    if args.baseline is None:
        ap.error("--baseline REV is required")
    from benchmarks import harness
    here = str(harness.ROOT)
    base_rev = harness.revision(args.baseline)
    this_rev = harness.revision(args.this or "HEAD")
    dirty = args.this is None and subprocess.run(["git", "status", "--porcelain", "dpib_taichi"], cwd=here,
                                                 capture_output=True, text=True).stdout.strip()
    this_name = this_rev + (" + uncommitted changes" if dirty else "") + ("" if args.this else " (the checkout)")
    machine = harness.machine_line(threads=args.threads, precision="f64")
    rows = []
    with tempfile.TemporaryDirectory() as base, tempfile.TemporaryDirectory() as other:
        harness.export_revision(base_rev, base)
        if args.this:
            harness.export_revision(this_rev, other)
        mine = other if args.this else here
        for g in args.grids:
            got = {"this": [], "base": []}
            for r in range(args.rounds):
                for who, root in (("this", mine), ("base", base)):
                    got[who].append(_run_child(root, g, args))
                    print(f"{g} round {r + 1} {who}: " + ", ".join(f"{k} {v:.2f}" for k, v in got[who][-1].items()),
                          flush=True)
            for part in PARTS:
                a = statistics.median(x[part] for x in got["this"])
                b = statistics.median(x[part] for x in got["base"])
                rows.append([g, part, f"{b:.2f}", f"{a:.2f}", f"{a / b:.3f}"])
            it_a = statistics.median(x["iterations"] for x in got["this"])
            it_b = statistics.median(x["iterations"] for x in got["base"])
            rows.append([g, "pressure iterations per step", f"{it_b:.1f}", f"{it_a:.1f}", f"{it_a / it_b:.3f}"])
    body = (f"Baseline {base_rev}, this checkout {this_name}. Grids and set-up: the module docstring of "
            f"benchmarks/flow_step_cost.py (a bed of eps 0.4 in the lower 40% with drag, gravity, MGPCG to "
            f"1e-8). Median over {args.rounds} alternating rounds of the mean over {args.steps} flow steps "
            f"(after {args.warm} untimed), a sync after each part.\n\n"
            + harness.markdown_table(["grid", "part", f"ms, {base_rev}", f"ms, {this_rev}", "ratio"], rows))
    cmd = harness.command("flow_step_cost", harness.argv_of(argv))
    path = harness.write_section("coupled_step", "Flow step against a baseline", body, cmd, machine,
                                 out=args.out)
    print(body)
    print(f"written: {path}")


if __name__ == "__main__":
    main()
