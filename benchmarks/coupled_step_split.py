"""Where a coupled step goes: the parts of a flow step and its DEM substeps on the paper's grid.

Scene: the paper's gas grid, a 6 x 6 x 12 cm box of 30 x 30 x 60 cells (2 mm), walls on every face
but the open top, air entering through z- at 0.1 m/s, gravity on; a bed of --beads glass beads
(0.5 mm, Gaussian sigma 0.02 mm, 2500 kg/m^3, Table 1 contacts) on the scene's jittered lattice
fill (`particles.count`, not fixed; a CPU-sized bed: 100,000 beads fill about 8 lattice layers,
4 mm, i.e. the two lowest cell layers; the paper's bed has 2.16 million). One coupled step = one
flow step (dt_f) + its n_sub DEM substeps, in the order of `Model.step` / `Model.flow_step`,
re-done here with a `ti.sync()` after each part:

    voidage      eps_old <- eps, Exchange.voidage
    interpolate  Exchange.interpolate (u^n, eps, grad p^n at the beads)
    drag         Exchange.drag (beta_a, bead forces)
    spread       Exchange.spread (beta_f, bv_f)
    predict      FlowSolver.predict (gas predictor, drag implicit)
    assemble     flow._assemble (A_f, b, p' = 0)            \
    solve        PressureSolver.solve                        > FlowSolver.project
    correct      flow._correct (u^{n+1}, p^{n+1})           /
    post         Exchange.interpolate + Exchange.drag_frozen (f_ext for the substeps)
    dem          n_sub x DEM.step (with the reorder every time.reorder_steps steps)

Every flow step solves the same pressure problem twice, from p' = 0 both times: first with
Jacobi-preconditioned CG (`solve(method="cg")`), then with MGPCG (the scene's solver, whose p'
is used), so both methods are timed on identical problems; the shares are given for a flow step
that uses one method. Wall seconds EXCLUDE compilation: --warm coupled steps (and one CG solve)
run first. A check row times --check plain `Model.step()` coupled steps (no inner syncs) to show
the split's syncs cost little.

Writes benchmarks/accuracy/coupled_split.csv and .md.

    python benchmarks/coupled_step_split.py [--beads 100000] [--steps 3] [--warm 2]
                                            [--tol 1e-8] [--threads N]
"""
import argparse
import copy
import csv
import os
import sys
import time

import numpy as np

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dpib_taichi import backend  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "accuracy")
BOX = [0.06, 0.06, 0.12]
CELLS = [30, 30, 60]
PARTS = ("voidage", "interpolate", "drag", "spread", "predict", "assemble", "solve", "correct",
         "post", "dem")


def build_model(beads, tol):
    from dpib_taichi import model as model_mod
    from dpib_taichi.scene import toml_text
    from dpib_taichi.scene.load import load_scene
    data = dict(name="coupled_split",
                domain=dict(size=BOX),
                particles=dict(diameter=5e-4, diameter_std=2e-5, density=2500.0, count=beads,
                               seed=1),
                contact=dict(k_n=100.0, e_n=0.97, e_t=0.33, friction=0.1),
                time=dict(end=1.0),
                fluid=dict(density=1.2, viscosity=1.8e-5, cells=CELLS, inflow_velocity=0.1,
                           tolerance=tol, solver="mgpcg", max_iterations=20000))
    sc = load_scene(text=toml_text.dumps(copy.deepcopy(data)), name="coupled_split")
    m = model_mod.build(sc)
    m.start()
    return sc, m


def split_step(m, times, iters):
    """One coupled step with a sync after each part; adds seconds to times[part]."""
    import taichi as ti

    from dpib_taichi.physics.fluid import flow as flow_mod
    grid, fl, ex = m.gas
    s = fl.pressure
    dt_f, t = m.n_sub * m.dt, m.time
    clock = [time.perf_counter()]

    def lap(part):
        ti.sync()
        now = time.perf_counter()
        times[part] = times.get(part, 0.0) + now - clock[0]
        clock[0] = now

    def assemble():
        flow_mod._assemble(grid.eps, grid.eps_old, grid.u_star, grid.v_star, grid.w_star,
                           grid.beta_x, grid.beta_y, grid.beta_z, ti.Vector(fl.bc_codes, ti.i32), *grid.h,
                           fl.rho, float(dt_f),
                           s.a_x, s.a_y, s.a_z, s.b, s.p)

    if m.reorder_steps and m.step_index % m.reorder_steps == 0 and m.step_index > 0:
        m.dem.reorder()  # Model.step does this before the flow step; counted with the DEM
    lap("dem")
    grid.eps_old.copy_from(grid.eps)
    ex.voidage()
    lap("voidage")
    ex.interpolate()
    lap("interpolate")
    ex.drag()
    lap("drag")
    ex.spread()
    lap("spread")
    fl.predict(dt_f, t)
    lap("predict")
    assemble()
    lap("assemble")
    it, res = s.solve(tol=fl.tol, max_iter=fl.max_iter, method="cg")
    iters.setdefault("cg", []).append((it, res))
    lap("solve_cg")
    s.p.fill(0.0)  # the same problem again, from p' = 0
    lap("reset")
    it, res = s.solve(tol=fl.tol, max_iter=fl.max_iter, method="mgpcg")
    iters.setdefault("mgpcg", []).append((it, res))
    lap("solve_mgpcg")
    flow_mod._correct(grid.u_star, grid.v_star, grid.w_star, grid.eps, grid.beta_x, grid.beta_y,
                      grid.beta_z, s.p, ti.Vector(fl.bc_codes, ti.i32), *grid.h, fl.rho,
                      float(dt_f), grid.u, grid.v, grid.w, grid.p)
    fl.last_dt = float(dt_f)
    m.last_solve = (it, res)
    lap("correct")
    ex.interpolate()
    ex.drag_frozen()
    lap("post")
    for k in range(m.n_sub):
        if k and m.reorder_steps and m.step_index % m.reorder_steps == 0:
            m.dem.reorder()
        m.dem.step(m.dt)
        m.step_index += 1
    lap("dem")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--beads", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=3, help="timed coupled steps")
    ap.add_argument("--warm", type=int, default=2, help="untimed coupled steps first")
    ap.add_argument("--check", type=int, default=2, help="plain Model.step coupled steps")
    ap.add_argument("--tol", type=float, default=1e-8)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    arch = backend.init(args.arch, args.precision, threads=args.threads)
    import taichi as ti
    t0 = time.perf_counter()
    sc, m = build_model(args.beads, args.tol)
    t_build = time.perf_counter() - t0
    n_sub, dt_f = m.n_sub, m.n_sub * m.dt
    print(f"{m.dem.n[None]} beads, cells {CELLS}, n_sub = {n_sub}, dt = {m.dt:.3e} s, "
          f"dt_f = {dt_f:.3e} s; build + start {t_build:.1f} s", flush=True)
    t0 = time.perf_counter()
    for _ in range(args.warm * n_sub):
        m.step()
    split_step(m, {}, {})  # compiles the CG path too
    ti.sync()
    t_warm = time.perf_counter() - t0
    print(f"warm-up ({args.warm} coupled steps + 1 split step) {t_warm:.1f} s", flush=True)

    times, iters = {}, {}
    for i in range(args.steps):
        split_step(m, times, iters)
        print(f"step {i}: cg {iters['cg'][-1]}, mgpcg {iters['mgpcg'][-1]}", flush=True)
    t0 = time.perf_counter()
    for _ in range(args.check * n_sub):
        m.step()
    ti.sync()
    plain = (time.perf_counter() - t0) / args.check
    ms = {k: 1e3 * v / args.steps for k, v in times.items()}
    gas_common = sum(ms[k] for k in ("voidage", "interpolate", "drag", "spread", "predict",
                                     "assemble", "correct", "post"))
    rows = []
    for meth in ("mgpcg", "cg"):
        solve = ms[f"solve_{meth}"]
        flow_ms = gas_common + solve
        coupled = flow_ms + ms["dem"]
        it = [x[0] for x in iters[meth]]
        rows.append(dict(method=meth, beads=int(m.dem.n[None]), cells="x".join(map(str, CELLS)),
                         n_sub=n_sub, tol=args.tol, iterations_mean=float(np.mean(it)),
                         iterations=" ".join(map(str, it)),
                         rel_residual_max=max(x[1] for x in iters[meth]),
                         **{f"{k}_ms": ms[k] for k in ("voidage", "interpolate", "drag", "spread",
                                                        "predict", "assemble")},
                         solve_ms=solve, correct_ms=ms["correct"], post_ms=ms["post"],
                         flow_step_ms=flow_ms, dem_ms=ms["dem"], dem_ms_per_substep=ms["dem"] / n_sub,
                         coupled_step_ms=coupled, solve_share_flow=solve / flow_ms,
                         solve_share_coupled=solve / coupled,
                         project_share_flow=(ms["assemble"] + solve + ms["correct"]) / flow_ms))
        print(f"{meth}: solve {solve:.2f} ms ({np.mean(it):.1f} iterations), flow step "
              f"{flow_ms:.2f} ms, coupled step {coupled:.1f} ms: solve share "
              f"{solve / flow_ms:.1%} of the flow step, {solve / coupled:.2%} of the coupled step")
    print(f"plain Model.step coupled step (mgpcg, no inner syncs): {1e3 * plain:.1f} ms")

    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "coupled_split.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    threads = args.threads or os.cpu_count()
    r = rows[0]
    with open(os.path.join(OUT, "coupled_split.md"), "w") as fh:
        fh.write(f"# Coupled step split at 30 x 30 x 60 cells\n\n"
                 f"`benchmarks/coupled_step_split.py --beads {args.beads} --steps {args.steps}`: "
                 f"6 x 6 x 12 cm box, 2 mm cells, {r['beads']} beads of 0.5 mm on the lattice fill "
                 f"(free, gravity on), inflow 0.1 m/s, pressure tol {args.tol:g}; n_sub = {n_sub} "
                 f"DEM steps of {m.dt:.3e} s per flow step of {dt_f:.3e} s; arch = {arch}, "
                 f"precision = {args.precision}, threads = {threads}. Mean ms over {args.steps} "
                 f"coupled steps after {args.warm} warm-up steps (compile excluded), a sync after "
                 f"each part. Both solvers solve the same problem each flow step. The bed "
                 f"starts from the loose lattice, so these are the first flow steps of a run "
                 f"(gas start-up transient, beads settling).\n\n")
        parts = ("voidage", "interpolate", "drag", "spread", "predict", "assemble")
        fh.write("| part | ms (mgpcg step) | ms (cg step) |\n|---|---|---|\n")
        for k in parts:
            fh.write(f"| {k} | {r[k + '_ms']:.2f} | {rows[1][k + '_ms']:.2f} |\n")
        fh.write(f"| **pressure solve** | **{r['solve_ms']:.2f}** ({r['iterations_mean']:.1f} it) | "
                 f"**{rows[1]['solve_ms']:.2f}** ({rows[1]['iterations_mean']:.1f} it) |\n")
        for k in ("correct", "post"):
            fh.write(f"| {k} | {r[k + '_ms']:.2f} | {rows[1][k + '_ms']:.2f} |\n")
        fh.write(f"| flow step | {r['flow_step_ms']:.2f} | {rows[1]['flow_step_ms']:.2f} |\n")
        fh.write(f"| {n_sub} DEM substeps | {r['dem_ms']:.1f} ({r['dem_ms_per_substep']:.2f} each) "
                 f"| same |\n")
        fh.write(f"| coupled step | {r['coupled_step_ms']:.1f} | {rows[1]['coupled_step_ms']:.1f} |\n\n")
        fh.write("| method | iterations per solve | solve share of the flow step | "
                 "projection (assemble + solve + correct) share | solve share of the coupled step |\n"
                 "|---|---|---|---|---|\n")
        for q in rows:
            fh.write(f"| {q['method']} | {q['iterations']} | {q['solve_share_flow']:.1%} | "
                     f"{q['project_share_flow']:.1%} | {q['solve_share_coupled']:.2%} |\n")
        fh.write(f"\nCheck: {args.check} plain `Model.step()` coupled steps (mgpcg, no inner "
                 f"syncs) took {1e3 * plain:.1f} ms each against {r['coupled_step_ms']:.1f} ms "
                 f"for the split mgpcg step (the reset between the two solves, "
                 f"{ms['reset']:.2f} ms, is in neither). Build + start {t_build:.1f} s, "
                 f"warm-up {t_warm:.1f} s.\n")
    print("wrote", os.path.join(OUT, "coupled_split.{csv,md}"))


if __name__ == "__main__":
    main()
