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

Writes the tables into the results page DIR/coupled_step.md.

    python -m benchmarks.coupled_step_split [--beads 100000] [--steps 3] [--warm 2] [--check 2]
                                            [--tol 1e-8] [--threads N] [--out DIR]
"""
import argparse
import time

import numpy as np

from benchmarks import harness

BOX = [0.06, 0.06, 0.12]
CELLS = [30, 30, 60]
PARTS = ("voidage", "interpolate", "drag", "spread", "predict", "assemble", "solve", "correct",
         "post", "dem")


def build_model(beads, tol):
    from dpib_taichi import model as model_mod
    from dpib_taichi.validation import scene_from
    data = dict(name="coupled_split",
                domain=dict(size=BOX),
                particles=dict(diameter=5e-4, diameter_std=2e-5, density=2500.0, count=beads,
                               seed=1),
                contact=dict(k_n=100.0, e_n=0.97, e_t=0.33, friction=0.1),
                time=dict(end=1.0),
                fluid=dict(density=1.2, viscosity=1.8e-5, cells=CELLS, inflow_velocity=0.1,
                           tolerance=tol, solver="mgpcg", max_iterations=20000))
    sc = scene_from(data, "coupled_split")
    m = model_mod.build(sc)
    m.start()
    return sc, m


def split_step(m, times, iters):
    """One coupled step with a sync after each part; adds seconds to times[part]."""
    import taichi as ti

    grid, fl, ex = m.gas.grid, m.gas.flow, m.gas.exchange
    s = fl.pressure
    dt_f, t = m.n_sub * m.dt, m.time
    clock = [time.perf_counter()]

    def lap(part):
        ti.sync()
        now = time.perf_counter()
        times[part] = times.get(part, 0.0) + now - clock[0]
        clock[0] = now

    def assemble():
        fl.assemble(dt_f)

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
    fl.correct(dt_f)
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
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--beads", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=3, help="timed coupled steps")
    ap.add_argument("--warm", type=int, default=2, help="untimed coupled steps first")
    ap.add_argument("--check", type=int, default=2, help="plain Model.step coupled steps")
    ap.add_argument("--tol", type=float, default=1e-8)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    arch = harness.init(args.arch, args.precision, threads=args.threads)
    machine = harness.machine_line(arch, args.threads, args.precision)
    import taichi as ti
    t0 = time.perf_counter()
    _sc, m = build_model(args.beads, args.tol)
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
        rows.append(dict(method=meth, iterations_mean=float(np.mean(it)), iterations=" ".join(map(str, it)),
                         solve_ms=solve, flow_step_ms=flow_ms, coupled_step_ms=coupled,
                         solve_share_flow=solve / flow_ms, solve_share_coupled=solve / coupled,
                         project_share_flow=(ms["assemble"] + solve + ms["correct"]) / flow_ms))
        print(f"{meth}: solve {solve:.2f} ms ({np.mean(it):.1f} iterations), flow step "
              f"{flow_ms:.2f} ms, coupled step {coupled:.1f} ms: solve share "
              f"{solve / flow_ms:.1%} of the flow step, {solve / coupled:.2%} of the coupled step")
    print(f"plain Model.step coupled step (mgpcg, no inner syncs): {1e3 * plain:.1f} ms")

    r, c = rows
    parts = [[k, f"{ms[k]:.2f}", f"{ms[k]:.2f}"] for k in ("voidage", "interpolate", "drag", "spread",
                                                             "predict", "assemble")]
    parts.append(["**pressure solve**", f"**{r['solve_ms']:.2f}** ({r['iterations_mean']:.1f} it)",
                  f"**{c['solve_ms']:.2f}** ({c['iterations_mean']:.1f} it)"])
    parts += [[k, f"{ms[k]:.2f}", f"{ms[k]:.2f}"] for k in ("correct", "post")]
    parts.append(["flow step", f"{r['flow_step_ms']:.2f}", f"{c['flow_step_ms']:.2f}"])
    parts.append([f"{n_sub} DEM substeps", f"{ms['dem']:.1f} ({ms['dem'] / n_sub:.2f} each)", "same"])
    parts.append(["coupled step", f"{r['coupled_step_ms']:.1f}", f"{c['coupled_step_ms']:.1f}"])
    shares = [[q["method"], q["iterations"], f"{q['solve_share_flow']:.1%}", f"{q['project_share_flow']:.1%}",
               f"{q['solve_share_coupled']:.2%}"] for q in rows]
    body = (f"6 x 6 x 12 cm box, {' x '.join(map(str, CELLS))} cells of 2 mm, {int(m.dem.n[None])} beads of "
            f"0.5 mm on the lattice fill (free, gravity on), inflow 0.1 m/s, pressure tol {args.tol:g}; "
            f"n_sub = {n_sub} DEM steps of {m.dt:.3e} s per flow step of {dt_f:.3e} s. Mean ms over "
            f"{args.steps} coupled steps after {args.warm} warm-up steps (compile excluded), a sync after "
            "each part; both solvers solve the same problem each flow step. The bed starts from the loose "
            "lattice, so these are the first flow steps of a run (beads settling, few contacts: the DEM "
            "substeps are cheaper than in a settled bed).\n\n"
            + harness.markdown_table(["part", "ms (mgpcg step)", "ms (cg step)"], parts) + "\n"
            + harness.markdown_table(["method", "iterations per solve", "solve share of the flow step",
                                      "projection (assemble + solve + correct) share",
                                      "solve share of the coupled step"], shares)
            + f"\nCheck: {args.check} plain `Model.step()` coupled steps (mgpcg, no inner syncs) took "
            f"{1e3 * plain:.1f} ms each against {r['coupled_step_ms']:.1f} ms for the split mgpcg step. "
            f"Build + start {t_build:.1f} s, warm-up {t_warm:.1f} s.\n")
    print("wrote", harness.write_section("coupled_step", "Coupled step at 30 x 30 x 60 cells", body,
                                         harness.command("coupled_step_split", argv), machine,
                                         "Coupled step profile",
                                         "Where a coupled step (one flow step and its DEM substeps) "
                                         "spends its time, part by part.", out=args.out))


if __name__ == "__main__":
    main()
