"""Accuracy report: each reference case's error against the knob that controls it, and its cost.

    python -m benchmarks.accuracy [--quick] [--cases NAME ...] [--no-f32] [--no-mixed] [--threads N]
                                  [--out DIR]
    python -m benchmarks.accuracy --rewrite [--out DIR]

For every registered case (``CASES``; the set-ups and references live in dpib_taichi.validation)
the script runs the case at several settings of its knob and records, per setting: the error
against the case's reference, the wall seconds of the work that produces it (compilation
excluded: each case warms its Taichi objects up first and reports that as `compile_s`) and,
where beads move, particle-steps per second. Each case runs in f64 in this process, and in
children at the other two precisions of ``time.precision``: ``mixed`` (f32 bead velocities,
forces, spring histories and exchange coefficients; f64 positions, sums, gas and pressure) and
``f32`` (Taichi's precision is fixed per process; a child is this module with ``--precision
mixed|f32 --json-out FILE``). The observed order of each error series is the
least-squares slope of log(error) against log(knob) over all its settings, positive when the
error falls as the knob refines (dpib_taichi.validation.observed_order); it is shown next to
the order the method promises.

Writes, per case NAME, under DIR/accuracy/: ``report_NAME.csv`` (every row), ``report_NAME.md``
(tables, the precisions side by side), ``report_NAME.png`` (log-log error against wall seconds)
and ``report_NAME.json`` (the raw results, from which ``--rewrite`` redraws everything); and
replaces the case's section of the results page DIR/accuracy.md. DIR: benchmarks/results, or
benchmarks/results/quick with ``--quick`` (fewer settings, smaller grids, the cases marked
full_only left out; git-ignored).

Adding a case is one function: decorate ``def my_case(ctx) -> list[dict]`` with
``@register("name", title=..., knob=..., promised=...)``; it returns series made by
:func:`series` (rows of setting, error, wall_s, particle_steps_per_s and any extra columns)
and reads ``ctx.quick`` and ``ctx.precision`` to pick its settings. ``full_only=True`` leaves a
case out of quick mode (ten_cate, crater); ``f32_child=False`` leaves it out of both children
(crater: its runs are subprocesses of the CLI, and its f32 and mixed points are its own series);
``mixed_child=False`` out of the mixed child alone (a case with no "low" field, where mixed is
f64 by construction: poisson, channel).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from benchmarks import harness
from dpib_taichi.validation import observed_order

PAGE = "accuracy"
PRECISIONS = ("f64", "mixed", "f32")  # the report's columns, in this order
PAGE_TITLE = "Accuracy and convergence"
PAGE_INTRO = (
    "Each reference case of `dpib_taichi.validation` against the knob that controls its error, "
    "in f64, mixed and f32 (`time.precision`; `python -m benchmarks.accuracy`). Order: the least-squares slope of "
    "log(error) against log(knob) over all settings, positive when the error falls as the knob "
    "refines. Wall seconds exclude compilation. Per-case tables, CSV and plots: "
    "`accuracy/report_<case>.{md,csv,png}` beside this page.")


# ------------------------------------------------------------------ registry
@dataclass
class Case:
    name: str
    title: str
    knob: str
    promised: str
    func: Callable
    notes: str = ""
    f32_quick: bool = True  # also run in the f32 child in quick mode (cheap compiles only)
    full_only: bool = False  # not run in quick mode
    f32_child: bool = True   # run in the children at all (False: the case handles precision itself)
    mixed_child: bool = True  # run in the mixed child (False: no "low" field, so mixed is f64)


CASES: dict[str, Case] = {}


def register(name: str, title: str, knob: str, promised: str, notes: str = "", f32_quick: bool = True,
             full_only: bool = False, f32_child: bool = True, mixed_child: bool = True):
    """Decorator: add ``func(ctx) -> list of series`` to CASES under name (report order = order
    of registration). f32_quick = False leaves the case out of the f32 child in quick mode (every
    new grid compiles the flow solver again, several seconds each without a warm cache);
    full_only = True leaves it out of quick mode altogether; f32_child = False leaves it out of
    the children in every mode; mixed_child = False out of the mixed child."""
    def deco(func):
        CASES[name] = Case(name, title, knob, promised, func, notes, f32_quick, full_only, f32_child,
                           mixed_child)
        return func
    return deco


@dataclass
class Context:
    quick: bool
    precision: str
    log: Callable = print
    compile_s: dict = field(default_factory=dict)
    threads: int | None = None  # CPU threads of this run (passed on to the cases' subprocesses)


def series(label: str, knob: str, refine: str, promised, rows: list, unit: str = "",
           fit: bool = True) -> dict:
    """One error series. refine: "up" (a larger knob value is finer: steps, cells) or "down"
    (a smaller one is: cell size, tolerance). promised: the order the method promises (float)
    or None where it promises no convergence. rows: dicts with at least setting, error,
    wall_s, particle_steps_per_s (None where there are no beads)."""
    return {"label": label, "knob": knob, "refine": refine, "promised": promised, "rows": rows,
            "unit": unit, "fit": fit}


def fitted_order(s: dict) -> float:
    """The observed order of a series (nan with fewer than two finite positive errors)."""
    return observed_order([r["setting"] for r in s["rows"]], [r["error"] for r in s["rows"]], s["refine"])


# ------------------------------------------------------------------ (a) binary collision
@register("binary_collision", title="Binary collision (Table-1 glass, linear spring-dashpot)",
          knob="DEM steps per collision time t_c", promised="2 (e_n and t_c)",
          notes="dpib_taichi.validation.collision: two 0.5 mm glass beads head on at 0.1 m/s (and "
                "one onto the floor), k_n = 100 N/m, e_n = 0.97, e_t = 0.33, mu = 0.1, no gravity. "
                "Reference: the analytic linear spring-dashpot (restitution exactly e_n, duration "
                "t_c). Promise: second order in dt (velocity Verlet with predicted dashpot "
                "velocities and the contact window integrated exactly). In f32 the errors level off "
                "where the rounding of the bead centres (one f32 ulp of a coordinate 2 mm from the "
                "origin is 2.3e-10 m, ~1e-4 of the largest overlap) takes over from the time step.")
def binary_collision(ctx: Context):
    from dpib_taichi.validation import collision
    settings = [10, 20, 50, 100, 200]
    t0 = time.perf_counter()
    collision.collide(20, False, ctx.precision)  # compile (bead-bead and bead-wall share the kernels)
    collision.collide(20, True, ctx.precision)
    ctx.compile_s["binary_collision"] = time.perf_counter() - t0
    out = []
    for wall, what in ((False, "bead-bead"), (True, "bead-wall")):
        e_rows, t_rows = [], []
        for N in settings:
            r = collision.collide(N, wall, ctx.precision)
            e_err, t_err = collision.errors(r)
            common = dict(setting=N, wall_s=r["wall_s"], steps=r["steps"], dt_s=r["dt"],
                          particle_steps_per_s=r["beads"] * r["steps"] / r["wall_s"])
            e_rows.append(dict(common, error=e_err, measured=r["e"], exact=collision.E_N))
            t_rows.append(dict(common, error=t_err, measured=r["duration"], exact=r["t_c"]))
            ctx.log(f"  {what} t_c/{N}: e_n err {e_err:.3e}, t_c err {t_err:.3e}, {r['wall_s']:.3f} s")
        out.append(series(f"e_n, {what}", "steps per t_c", "up", 2.0, e_rows))
        out.append(series(f"t_c, {what}", "steps per t_c", "up", 2.0, t_rows))
    return out


# ------------------------------------------------------------------ (b) Poisson, channel
@register("poisson", title="Poisson manufactured solution (pressure solver, MGPCG)",
          knob="cells per direction n (n^3 grid)", promised="2 (max and RMS error)",
          notes="dpib_taichi.validation.poisson: div(a grad p) = b with variable a, Neumann on five "
                "faces and p = 0 on z+, exact p = cos cos cos. 7-point finite volumes: second order "
                "(tests/validation/test_poisson.py). MGPCG to relative residual 1e-10 (f64) or 1e-4 "
                "(f32: its residual floor grows like n^2 times the f32 epsilon, so 128^3 is not "
                "attempted in f32). Not run under mixed: the pressure solve is f64 there.",
          mixed_child=False)
def poisson(ctx: Context):
    from dpib_taichi import backend
    from dpib_taichi.physics.fluid.pressure import SolverNotConverged
    from dpib_taichi.validation import poisson as case
    f32 = ctx.precision == "f32"
    sizes = [8, 16, 32] if ctx.quick else ([8, 16, 32, 64] if f32 else [8, 16, 32, 64, 128])
    tol = 1e-4 if f32 else 1e-10
    dtype = backend.np_real()
    rows_max, rows_rms = [], []
    compile_s = 0.0
    for n in sizes:
        try:
            r = case.solve(n, "mgpcg", tol, dtype, max_iter=100)
        except SolverNotConverged as exc:
            ctx.log(f"  n={n}: {exc}")
            r = dict(n=n, iterations=exc.iterations, rel_residual=exc.residual, max_error=float("nan"),
                     rms_error=float("nan"), wall_s=float("nan"), first_call_s=float("nan"))
        compile_s += r["first_call_s"] if math.isfinite(r["first_call_s"]) else 0.0
        common = dict(setting=n, wall_s=r["wall_s"], particle_steps_per_s=None, tol=tol,
                      iterations=r["iterations"], rel_residual=r["rel_residual"],
                      compile_s=r["first_call_s"])
        rows_max.append(dict(common, error=r["max_error"]))
        rows_rms.append(dict(common, error=r["rms_error"]))
        ctx.log(f"  n={n}: max err {r['max_error']:.4e}, {r['iterations']} its, {r['wall_s']:.3f} s")
    ctx.compile_s["poisson"] = compile_s
    return [series("max error", "n", "up", 2.0, rows_max),
            series("RMS error", "n", "up", 2.0, rows_rms)]


@register("channel", title="Plane channel flow (gas flow step, no-slip walls)",
          knob="cells across the channel n (grid n x 2 x 2)", promised="2 (max error)",
          notes="dpib_taichi.validation.channel: body-force-driven channel from rest to 12 decay "
                "times at 0.9 of the viscous limit; reference the parabola; the error is the "
                "ghost-value no-slip wall, (h/L)^2 (tests/validation/test_flow.py). Wall seconds: "
                "the march (steps ~ n^2 at the viscous limit). The pressure rhs is zero up to the "
                "predictor's round-off here (one ulp of v along the channel once the flow is near "
                "steady), so the case tests the predictor, not the solver: MGPCG to 1e-10 in f64, to "
                "1e-3 in f32, where a solve stalls on a round-off rhs at about 1e-7 n^2 of it "
                "(2.5e-5 at n = 16, above the loader's f32 floor of 1e-5). Not run under mixed: "
                "the gas and the pressure are f64 there.", f32_quick=False, mixed_child=False)
def channel(ctx: Context):
    from dpib_taichi.validation import channel as case
    sizes = [4, 8, 16] if ctx.quick else [4, 8, 16, 32, 64]
    rows = []
    compile_s = 0.0
    for n in sizes:
        r = case.run(n, "mgpcg", 1e-3 if ctx.precision == "f32" else 1e-10)
        compile_s += r["first_call_s"]
        rows.append(dict(setting=n, error=r["max_error"], wall_s=r["wall_s"], particle_steps_per_s=None,
                         steps=r["steps"], rms_error=r["rms_error"], expected=r["expected_max"],
                         last_change=r["last_change"], compile_s=r["first_call_s"]))
        ctx.log(f"  n={n}: max err {r['max_error']:.4e} ((h/L)^2 = {r['expected_max']:.4e}), "
                f"{r['steps']} steps, {r['wall_s']:.2f} s")
    ctx.compile_s["channel"] = compile_s
    return [series("max error / v_max", "n", "up", 2.0, rows)]


# ------------------------------------------------------------------ (c) Ergun fixed bed
@register("ergun", title="Fixed bed against Ergun (gas + fixed beads, drag coupling)",
          knob="cell size h (mm) and pressure-solver tolerance", promised="none (closure comparison, "
          "bounded by 5%); no tolerance dependence at steady state",
          notes="dpib_taichi.validation.ergun: 16,456 fixed 0.5 mm beads (lattice fill) in a 12 x 12 "
                "x 48 mm box, air in through z-. Error: dP/L of the interior bed cells against Ergun "
                "at their eps (layer mean: the test's definition; core: the columns touching no side "
                "wall, at their own eps and superficial velocity). The lattice fill leaves a gap at "
                "the side walls, so the wall columns hold less solid and carry more gas: the 12 mm "
                "box measures that channelling, which does not vanish with h, so no order is "
                "promised. Full mode adds the `interior` series: the same bed on a box twice as wide "
                "(24 x 24 x 48 mm), the columns at least two cells from the side walls, out of reach "
                "of the wall channel. The pressure solve is for the increment p', which goes to "
                "zero at steady state, so the tolerance series should be flat. particle-steps/s: "
                "beads x flow steps / wall s (fixed beads: no DEM work; each flow step spreads, "
                "interpolates and drags every bead once).", f32_quick=False)
def ergun(ctx: Context):
    from dpib_taichi.validation import ergun as case
    f32 = ctx.precision == "f32"
    if ctx.quick:
        cells_mm, Us, end = [3.0, 2.0], [0.10], 0.004
        tols = [1e-3, 1e-4] if f32 else [1e-4, 1e-8]
    else:
        cells_mm, Us, end = [3.0, 2.0, 1.5], [0.05, 0.10], 0.01
        tols = [1e-3, 1e-4] if f32 else [1e-4, 1e-6, 1e-10]
    res = {}
    compile_s = 0.0
    for hmm in cells_mm:
        cells = [round(L / (hmm * 1e-3)) for L in case.BOX]
        t0 = time.perf_counter()
        # warm-up: 6 flow steps = 126 DEM steps, past the first bead reorder (every 100 steps)
        case.run(cells, Us[0], tols[0], "mgpcg", end, flow_steps=6, precision=ctx.precision)
        compile_s += time.perf_counter() - t0
        for tol in tols:
            for U in Us:
                r = case.run(cells, U, tol, "mgpcg", end, precision=ctx.precision)
                res[hmm, tol, U] = r
                ctx.log(f"  h={hmm} mm tol={tol:.0e} U={U}: err {r['rel_error']:+.3%}, core "
                        f"{r['rel_error_core']:+.3%}, steady after {r['steady_s']:.2f} s")
    ctx.compile_s["ergun"] = compile_s

    def row(r, key, setting, **extra):
        return dict(setting=setting, error=abs(r[key]), signed_error=r[key], wall_s=r["steady_s"],
                    run_wall_s=r["wall_s"], particle_steps_per_s=r["beads"] * r["flow_steps"] / r["wall_s"],
                    h_mm=r["h_mm"], tol=r["tol"], U=r["U"], eps=r[key.replace("rel_error", "eps")],
                    dPdL=r["dPdL"] if key == "rel_error" else r["dPdL_core"], beads=r["beads"],
                    mean_iterations=r["mean_iterations"], flow_steps=r["flow_steps"],
                    steady_steps=r["steady_steps"], half_change=r["half_change"], **extra)
    out = []
    tight = tols[-1]
    for U in Us:
        for key, what in (("rel_error", "layer mean"), ("rel_error_core", "core")):
            out.append(series(f"{what}, U = {U:g} m/s, tightest tol, vs h", "h mm", "down", None,
                              [row(res[h, tight, U], key, h) for h in cells_mm]))
    finest = cells_mm[-1]
    for U in Us:
        out.append(series(f"layer mean, U = {U:g} m/s, h = {finest:g} mm, vs tol", "tol", "down", None,
                          [row(res[finest, t, U], "rel_error", t) for t in tols]))
    if not ctx.quick:
        wide, U = [0.024, 0.024, 0.048], 0.10
        rows = []
        for hmm in cells_mm:
            cells = [round(L / (hmm * 1e-3)) for L in wide]
            t0 = time.perf_counter()
            case.run(cells, U, tight, "mgpcg", end, flow_steps=6, precision=ctx.precision, box=wide, ring=2)
            ctx.compile_s["ergun"] += time.perf_counter() - t0
            r = case.run(cells, U, tight, "mgpcg", end, precision=ctx.precision, box=wide, ring=2)
            rows.append(row(r, "rel_error_core", hmm, layer_mean_error=r["rel_error"]))
            ctx.log(f"  24 mm box, h={hmm} mm: interior err {r['rel_error_core']:+.3%}, layer mean "
                    f"{r['rel_error']:+.3%}, {r['beads']} beads, steady after {r['steady_s']:.2f} s")
        out.append(series(f"interior (>= 2 cells from the side walls), 24 mm box, U = {U:g} m/s, "
                          "tightest tol, vs h", "h mm", "down", None, rows))
    return out


# ------------------------------------------------------------------ (d) IB drag, fixed sphere
def _f32_tolerance(tol: float, cells=None) -> float:
    """A pressure tolerance the f32 solve reaches: at least the loader's F32_MIN_TOLERANCE, and
    with cells given its grid-size floor (f32_min_tolerance)."""
    from dpib_taichi.scene.load import F32_MIN_TOLERANCE, f32_min_tolerance
    return max(tol, F32_MIN_TOLERANCE if cells is None else f32_min_tolerance(cells))


IB_RE = 50.0


@register("ib_drag", title="Fixed sphere in uniform flow (immersed boundary) against Schiller-Naumann",
          knob="sphere diameter per cell D/h", promised="none (immersed boundary with a calibrated "
          "retraction r_d = 0.5: no clean order)",
          notes="dpib_taichi.validation.ib_drag: a fixed sphere (D = 1 cm) at Re = 50 in a box "
                "8 D x 8 D x 12.8 D (free-slip side walls, uniform inflow U through a plate 4 D "
                "upstream of the centre, open outflow), eps = 1, no beads, n_md = 3 forcing passes, "
                "markers retracted by r_d h = 0.5 h; started from uniform flow and marched 8 D/U at "
                "the explicit limit of flow_dt. The box is fixed in units of D, so D/h changes the "
                "resolution only. Reference: Schiller-Naumann, C_D = (24/Re)(1 + 0.15 Re^0.687) = "
                "1.538, a correlation for the unbounded sphere; the 8 D box and the inflow plate "
                "confine the flow, which raises C_D (ib_drag.md measures it). Error: |C_D/C_SN - 1| "
                "after the last step (signed_error keeps the sign). No order is promised: the "
                "retraction offsets the forcing kernel's thickening of the sphere by a fixed "
                "fraction of h, so the error is a difference of two resolution-dependent terms and "
                "its sign can change along D/h. wall_s: the march after the first step (the first "
                "step, with the build and the compile of the new grid, is compile_s). Quick mode: "
                "D/h 4 and 5 only. f32 (full mode only): pressure tolerance at the loader's f32 "
                "floor (1e-5; 1e-6 in f64).", f32_quick=False)
def ib_drag(ctx: Context):
    from dpib_taichi.validation import ib_drag as case
    re = IB_RE
    dhs = [4.0, 5.0] if ctx.quick else [4.0, 5.0, 8.0, 10.0]
    t_end, length = case.T_END[re], case.LENGTH[re]
    tol = _f32_tolerance(1e-6) if ctx.precision == "f32" else 1e-6
    ref = case.schiller_naumann(re)
    rows = []
    compile_s = 0.0
    for dh in dhs:
        cells = case.box_cells(dh, width=case.WIDTH, length=length)
        r = case.run(re, cells=cells, t_end=t_end, dh=dh, rd=case.RD, tol=tol)
        compile_s += r["first_step_s"]
        err = r["cd"] / ref - 1.0
        rows.append(dict(setting=dh, error=abs(err), signed_error=err, wall_s=r["march_s"],
                         particle_steps_per_s=None, cd=r["cd"], cd_sn=ref, cells=r["n_cells"],
                         steps=r["steps"], drift_last_DU=r["drift"], slip=r["slip"],
                         first_s=r["first_step_s"], total_s=r["wall_s"], re=re, rd=case.RD,
                         box=f"{case.WIDTH:g} x {case.WIDTH:g} x {length:g} D", t_end_DU=t_end, tol=tol))
        ctx.log(f"  Re = {re:g}, D/h = {dh:g}: C_D = {r['cd']:.4f} (SN {ref:.4f}), error {err:+.2%}, "
                f"drift over the last D/U {r['drift']:+.2%}, {r['steps']} steps, march {r['march_s']:.1f} s")
    ctx.compile_s["ib_drag"] = compile_s
    return [series(f"|C_D/C_SN - 1|, Re = {re:g}, r_d = {case.RD:g}", "D/h", "up", None, rows)]


# ------------------------------------------------------------------ (e) ten Cate settling sphere
TEN_CATE_DH = {5: (), 8: None}  # D/h -> scene overrides (None: ten_cate.FINE)


@register("ten_cate", title="Settling sphere against experiment (ten Cate et al. 2002, E2 and E4)",
          knob="sphere diameter per cell D/h", promised="none (comparison with an experiment; the "
          "issue's bounds: 10% at D/h = 5, 5% at D/h = 8)",
          notes="dpib_taichi.validation.ten_cate (tests/validation/test_ten_cate.py has the set-up "
                "and the why): a nylon sphere (15 mm, 1120 kg/m^3) released from rest in silicone oil "
                "in a closed 100 x 100 x 160 mm tank, scenes/validation/ten_cate_E2.toml (Re 4.1) and "
                "ten_cate_E4.toml (Re 32), free intruder, immersed boundary (n_md = 3, r_d = 0.5). "
                "Reference: the measured peak settling velocity (PIV, ten Cate et al., Phys. Fluids "
                "14 (2002) 4012): E2 0.953 x 0.05992 = 0.05710 m/s, E4 0.955 x 0.12839 = 0.12261 m/s. "
                "Error: |u_peak/u_exp - 1| with u_peak the largest downward speed sampled after every "
                "flow step (signed_error keeps the sign). D/h 5: the scenes' 34 x 34 x 54 grid "
                "(D/h_eff = 5.09, D over the geometric-mean cell size: the dh_eff column); 8: "
                "fluid.cells = [54, 54, 86] (8.09). An experiment has its own uncertainty and the "
                "model has a time error too (explicit coupling), so no order is promised; "
                "passed_peak says whether the speed had fallen again by the end time. wall_s: the "
                "whole run (model build from the cache included); compile_s: a 0.05 s warm-up run "
                "per grid. Full mode only. f32: time.precision = \"f32\" and fluid.tolerance at the "
                "grid's f32 floor (the scenes' 1e-6 is below it).", f32_quick=False, full_only=True)
def ten_cate(ctx: Context):
    from dpib_taichi.scene.load import load_scene
    from dpib_taichi.validation import ten_cate as tc
    compile_s = 0.0
    out = []
    grids = {dh: (tc.FINE if ov is None else ov) for dh, ov in TEN_CATE_DH.items()}
    if ctx.precision == "f32":  # the scene as run (Taichi is f32 here); its 1e-6 is below the f32 floor
        cells = {5: (34, 34, 54), 8: (54, 54, 86)}  # the scenes' grid and tc.FINE
        grids = {dh: (*tuple(ov), 'time.precision="f32"', f"fluid.tolerance={_f32_tolerance(1e-6, cells[dh])!r}")
                 for dh, ov in grids.items()}
    for ov in grids.values():  # compile each grid once (model.build(reuse=True) keeps it)
        t0 = time.perf_counter()
        tc.settle("E2", (*tuple(ov), "time.end=0.05"))
        compile_s += time.perf_counter() - t0
    ctx.compile_s["ten_cate"] = compile_s
    for exp, re_p in (("E2", 4.1), ("E4", 32)):
        u_exp = tc.U_MAX[exp]
        rows = []
        for dh, ov in grids.items():
            sc = load_scene(str(tc.scene_path(exp)), overrides=list(ov), place=False)
            size, cells = sc.data["domain"]["size"], sc.data["fluid"]["cells"]
            h_mean = float(np.prod([L / n for L, n in zip(size, cells)])) ** (1 / 3)
            dh_eff = sc.data["intruder"]["diameter"] / h_mean
            v, t, wall = tc.settle(exp, ov)
            i = int(np.argmax(v))
            err = float(v[i] / u_exp - 1.0)
            rows.append(dict(setting=dh, error=abs(err), signed_error=err, wall_s=wall,
                             particle_steps_per_s=None, u_peak=float(v[i]), u_exp=u_exp, t_peak=float(t[i]),
                             passed_peak=bool(i < len(v) - 1 and v[-1] < v[i]), dh_eff=dh_eff,
                             cells="x".join(map(str, cells)), flow_steps=len(v)))
            ctx.log(f"  {exp}, D/h = {dh} ({dh_eff:.2f}): u_peak = {v[i]:.5f} m/s at t = {t[i]:.3f} s, "
                    f"measured {u_exp:.5f}, error {err:+.2%}, {wall:.1f} s")
        out.append(series(f"|u_peak/u_exp - 1|, {exp} (Re {re_p:g})", "D/h", "up", None, rows))
    return out


# ------------------------------------------------------------------ (f) crater self-convergence
CRATER_SCENE = os.path.join(harness.ROOT, "scenes", "crater.toml")
CRATER_END = 0.06   # s: the intruder has stopped (t_stop ~ 44 ms after contact at 1 m/s)
CRATER_STEPS = [10, 20, 40]  # time.dem_steps_per_collision (20: the scene's default)
CRATER_CELLS = [12, 16]      # fluid.cells per direction (16: the scene's)
CRATER_TIMEOUT = 3 * 3600


def crater_point(out_dir: str, steps: int = 20, cells: int = 16, precision: str = "f64",
                 end: float = CRATER_END, threads=None, overrides=(), timeout=CRATER_TIMEOUT) -> dict:
    """One run of scenes/crater.toml through the CLI (a subprocess: its own Taichi precision),
    to end, written to out_dir/run.h5 and analysed with dpib_taichi.analysis.analyse_run.

    The [render] section cannot be removed by --set, so its interval is set beyond the end time
    (two frames, start and end; the renderer's time is hook time, not in wall_seconds); plots off,
    one snapshot at the end. The bed comes from the CLI's bed cache (the first run of a new code
    version prepares it). Returns final_depth (m), t_stop (s from contact), wall_s (the run file's
    wall_seconds: stepping only), steps, beads, particle_steps_per_s (beads x steps /
    wall_seconds), compile_s, status and the summary.
    """
    import h5py

    from dpib_taichi.analysis import analyse_run
    sets = [f"time.dem_steps_per_collision={int(steps)}", f"fluid.cells=[{cells},{cells},{cells}]",
            f'time.precision="{precision}"', f"time.end={end!r}", f"render.interval={10 * end:g}",
            "output.plots=false", f"output.snapshot_interval={end!r}", *overrides]
    cmd = [sys.executable, "-m", "dpib_taichi", "run", CRATER_SCENE, "--out", out_dir, "--force", "--quiet"]
    for s_ in sets:
        cmd += ["--set", s_]
    if threads:
        cmd += ["--threads", str(threads)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=harness.ROOT, check=False)
    process_s = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"crater run failed (rc {proc.returncode}): {' '.join(cmd)}\n"
                           f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    path = os.path.join(out_dir, "run.h5")
    with h5py.File(path, "r") as f:
        a = f.attrs
        wall = float(a["wall_seconds"])
        n_steps = int(a["steps"])
        beads = int(a["derived.n_beads"])
        info = dict(compile_s=float(a.get("compile_seconds", float("nan"))),
                    hook_s=float(a.get("hook_seconds", float("nan"))), status=str(a.get("status", "?")),
                    dt=float(a.get("derived.dt", float("nan"))))
    _k, summ = analyse_run(path)
    return dict(steps_per_tc=steps, cells=cells, precision=precision, end=end, final_depth=summ["final_depth"],
                t_stop=summ["t_stop"], wall_s=wall, steps=n_steps, beads=beads,
                particle_steps_per_s=beads * n_steps / wall if wall > 0 else float("nan"),
                process_s=process_s, summary=summ, **info)


@register("crater", title="Crater scene, self-convergence of final depth and stopping time",
          knob="DEM steps per collision time; gas cells per direction; float bits",
          promised="none asserted; self-convergence",
          notes="scenes/crater.toml: a 12 mm glass sphere at 1 m/s into the cached bed of about 47,000 "
                "1 mm glass beads (scenes/crater_bed.toml, prepared once by the CLI) in still air, run "
                "to t = 0.06 s through `python -m dpib_taichi run` (one subprocess per point) and "
                "analysed with dpib_taichi.analysis.analyse_run: final depth and stopping time (from "
                "contact). There is no reference solution: every error is relative to the finest run "
                "of its series, |x/x_ref - 1| (signed_error keeps the sign; the reference row has "
                "error None): time.dem_steps_per_collision 10 and 20 against 40 (16^3 gas cells, "
                "f64); fluid.cells 12^3 against 16^3 (t_c/20, f64); time.precision f32 (setting 32) "
                "and mixed (48) against f64 (64), t_c/20 and 16^3 (the scene's defaults; that run is shared by the "
                "three series; the f32 run's pressure tolerance is its default, 1e-5, against 1e-8 "
                "in f64). A small error says the observable has converged in that knob to within "
                "the error, not that it agrees with an experiment. wall_s: the run file's "
                "wall_seconds (stepping; compilation and the renderer's two frames excluded). Full "
                "mode only; the case sets its own precision (not run in the f32 child).",
          f32_quick=False, full_only=True, f32_child=False)
def crater(ctx: Context):
    runs = {}
    base = tempfile.mkdtemp(prefix="dpib_accuracy_crater_")
    plan = [(s, 16, "f64") for s in CRATER_STEPS] + [(20, c, "f64") for c in CRATER_CELLS if c != 16] \
        + [(20, 16, "mixed"), (20, 16, "f32")]
    for steps, cells, prec in plan:
        out = os.path.join(base, f"steps{steps}_cells{cells}_{prec}")
        r = crater_point(out, steps, cells, prec, threads=ctx.threads)
        runs[steps, cells, prec] = r
        ctx.log(f"  t_c/{steps}, {cells}^3 cells, {prec}: final depth {r['final_depth'] * 1e3:.4f} mm, "
                f"t_stop {r['t_stop'] * 1e3:.3f} ms, {r['steps']} steps, {r['wall_s']:.1f} s "
                f"({r['particle_steps_per_s']:.3g} particle-steps/s), status {r['status']}")
    ctx.compile_s["crater"] = sum(r["compile_s"] for r in runs.values() if math.isfinite(r["compile_s"]))

    def rows(keys, ref, setting):
        out = {}
        for q in ("final_depth", "t_stop"):
            x_ref = runs[ref][q]
            rr = []
            for k in keys:
                r = runs[k]
                err = None if k == ref else float(r[q] / x_ref - 1.0)
                rr.append(dict(setting=setting(k), error=None if err is None else abs(err), signed_error=err,
                               wall_s=r["wall_s"], particle_steps_per_s=r["particle_steps_per_s"],
                               value=r[q], reference_value=x_ref, steps_per_tc=k[0], cells=k[1],
                               precision_run=k[2], steps=r["steps"], beads=r["beads"], dt_s=r["dt"],
                               compile_s=r["compile_s"], status=r["status"]))
            out[q] = rr
        return out

    what = {"final_depth": "final depth", "t_stop": "stopping time"}
    by_steps = rows([(s, 16, "f64") for s in CRATER_STEPS], (max(CRATER_STEPS), 16, "f64"), lambda k: k[0])
    by_cells = rows([(20, c, "f64") for c in CRATER_CELLS], (20, max(CRATER_CELLS), "f64"), lambda k: k[1])
    bits = {"f32": 32, "mixed": 48, "f64": 64}
    by_prec = rows([(20, 16, "f32"), (20, 16, "mixed"), (20, 16, "f64")], (20, 16, "f64"), lambda k: bits[k[2]])
    out = []
    for q in ("final_depth", "t_stop"):
        out.append(series(f"{what[q]} vs steps per t_c (against t_c/{max(CRATER_STEPS)})", "steps per t_c",
                          "up", None, by_steps[q]))
    for q in ("final_depth", "t_stop"):
        out.append(series(f"{what[q]} vs gas cells (against {max(CRATER_CELLS)}^3)", "cells per direction",
                          "up", None, by_cells[q]))
    for q in ("final_depth", "t_stop"):
        out.append(series(f"{what[q]}, f32 and mixed against f64", "float bits", "up", None, by_prec[q], fit=False))
    shutil.rmtree(base, ignore_errors=True)
    return out


# ------------------------------------------------------------------ running
def run_cases(quick: bool, precision: str, names=None, log=print, threads=None) -> dict:
    """Run the named cases (default: all) in this process at the current Taichi precision;
    returns {"precision", "quick", "compile_s", "case_wall_s", "cases": {name: [series, ...]}}.
    In quick mode the full_only cases are skipped (also when named)."""
    ctx = Context(quick=quick, precision=precision, log=log, threads=threads)
    out = {}
    wall = {}
    for name in names or list(CASES):
        if quick and CASES[name].full_only:
            log(f"[{precision}] {name}: full mode only, skipped")
            continue
        log(f"[{precision}] {name}")
        t0 = time.perf_counter()
        out[name] = CASES[name].func(ctx)
        wall[name] = time.perf_counter() - t0
        log(f"[{precision}] {name}: {wall[name]:.1f} s (compile/warm-up {ctx.compile_s.get(name, 0.0):.1f} s)")
        for s in out[name]:
            for r in s["rows"]:
                r["precision"] = precision
    return dict(precision=precision, quick=quick, compile_s=ctx.compile_s, case_wall_s=wall, cases=out)


def child_names(precision: str, quick: bool, names=None) -> list:
    """The cases the child of ``precision`` ("f32" or "mixed") runs: those with f32_child (and
    for mixed mixed_child); in quick mode only those with f32_quick and not full_only. May be
    empty (then no child runs)."""
    names = list(names or CASES)
    return [n for n in names if CASES[n].f32_child and (precision != "mixed" or CASES[n].mixed_child)
            and (not quick or (CASES[n].f32_quick and not CASES[n].full_only))]


def run_subprocess(precision: str, quick: bool, names, threads=None, arch="cpu", timeout=1800,
                   log=print) -> dict:
    """The named cases in a child process at another precision (Taichi's is fixed per process)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "result.json")
        cmd = [sys.executable, "-m", "benchmarks.accuracy", "--precision", precision, "--json-out", path,
               "--arch", arch, "--cases", *names]
        if quick:
            cmd.append("--quick")
        if threads:
            cmd += ["--threads", str(threads)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=harness.ROOT, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"{precision} child failed (rc {proc.returncode}):\n{proc.stdout[-4000:]}\n"
                               f"{proc.stderr[-4000:]}")
        for line in proc.stdout.splitlines():
            log(line)
        with open(path) as fh:
            return json.load(fh)


def _jsonable(o):
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if isinstance(o, np.integer):
        return int(o)
    return o


def _num(v):
    return float("nan") if v is None else v


# ------------------------------------------------------------------ writing
def _fmt(v, spec=".3e"):
    return harness.fmt(v, spec)


def case_results(results: list[dict], name: str) -> dict:
    """{precision: [series, ...]} of one case from the per-precision results."""
    return {res["precision"]: res["cases"][name] for res in results if name in res["cases"]}


def write_case(name: str, by_prec: dict, meta: dict, out_dir: str):
    """accuracy/report_NAME.{csv,md,png,json} under out_dir for one case; by_prec: {precision:
    [series, ...]}; meta: date, machine, command, compile_s per precision."""
    case = CASES[name]
    folder = os.path.join(out_dir, "accuracy")
    os.makedirs(folder, exist_ok=True)
    stem = os.path.join(folder, f"report_{name}")
    with open(stem + ".json", "w") as fh:
        json.dump(_jsonable(dict(meta, case=name, results=by_prec)), fh, indent=1)
    all_rows = [dict(case=name, series=s["label"], knob=s["knob"], **r)
                for ss in by_prec.values() for s in ss for r in s["rows"]]
    keys = []
    for r in all_rows:
        keys += [k for k in r if k not in keys]
    with open(stem + ".csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in all_rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})

    precs = [p for p in PRECISIONS if p in by_prec]
    lines = [f"# {case.title}\n\n", f"    {meta['command']}\n\n", f"{meta['date']}; {meta['machine']}.\n\n",
             f"Knob: {case.knob}. Promised order: {case.promised}.\n\n", case.notes + "\n\n"]
    for p in precs:
        c = meta.get("compile_s", {}).get(p)
        if c is not None:
            lines.append(f"Compile / warm-up ({p}, excluded from the wall seconds): {c:.2f} s.  \n")
    base = by_prec[precs[0]]
    for i, s in enumerate(base):
        orders = ", ".join(f"{p} {fitted_order(by_prec[p][i]):.2f}" for p in precs if i < len(by_prec[p]))
        prom = "none" if s["promised"] is None else f"{s['promised']:g}"
        lines.append(f"\n## {s['label']}\n\nFitted order ({orders}); promised {prom}.\n\n")
        head = f"| {s['knob']} |" + "".join(f" error {p} | wall s {p} | particle-steps/s {p} |" for p in precs)
        lines.append(head + "\n|---|" + "---|---|---|" * len(precs) + "\n")
        settings = []
        for p in precs:
            if i < len(by_prec[p]):
                settings += [r["setting"] for r in by_prec[p][i]["rows"] if r["setting"] not in settings]
        for x in sorted(settings, reverse=s["refine"] == "down"):
            cells = [_fmt(x, "g")]
            for p in precs:
                rr = next((r for r in by_prec[p][i]["rows"] if r["setting"] == x), None) if i < len(by_prec[p]) else None
                if rr is None:
                    cells += ["-", "-", "-"]
                else:
                    e = rr["error"] if rr.get("signed_error") is None else rr["signed_error"]
                    cells += [_fmt(e), _fmt(rr["wall_s"], ".3f"), _fmt(rr["particle_steps_per_s"], ".3g")]
            lines.append("| " + " | ".join(cells) + " |\n")
    with open(stem + ".md", "w") as fh:
        fh.write("".join(lines))

    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    markers = "os^vDP*X"
    for i, s in enumerate(base):
        for p in precs:
            if i >= len(by_prec[p]):
                continue
            ss = by_prec[p][i]
            pts = [(r["wall_s"], r["error"], r["setting"]) for r in ss["rows"]
                   if r["error"] and r["wall_s"] and math.isfinite(_num(r["error"])) and r["error"] > 0
                   and math.isfinite(_num(r["wall_s"])) and r["wall_s"] > 0]
            if not pts:
                continue
            ax.loglog([q[0] for q in pts], [q[1] for q in pts], marker=markers[i % len(markers)],
                      linestyle={"f64": "-", "mixed": ":"}.get(p, "--"), color=f"C{i}",
                      label=f"{ss['label']} ({p}, order {fitted_order(ss):.2f})")
            if p == precs[0]:
                for q in pts:
                    ax.annotate(f"{q[2]:g}", (q[0], q[1]), fontsize=6, textcoords="offset points",
                                xytext=(3, 3))
    ax.set_xlabel("wall seconds (compile excluded)")
    ax.set_ylabel("error")
    ax.set_title(f"{case.title}\nknob: {case.knob}", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(stem + ".png", dpi=120)
    plt.close(fig)


def summary_markdown(name: str, by_prec: dict) -> str:
    """The case's rows of the results page: one per series, promised and fitted orders per
    precision, errors coarsest -> finest, wall and particle-steps/s ranges (f64)."""
    case = CASES[name]
    precs = [p for p in PRECISIONS if p in by_prec]
    head = (["series", "knob: settings", "promised"] + [f"order {p}" for p in precs]
            + [f"error {p} (coarsest -> finest)" for p in precs] + [f"wall s {precs[0]}", f"particle-steps/s {precs[0]}"])

    def span(v, spec):
        v = [x for x in v if x is not None and math.isfinite(x)]
        return f"{_fmt(min(v), spec)} - {_fmt(max(v), spec)}" if v else "-"

    rows = []
    for i, s in enumerate(by_prec[precs[0]]):
        prom = "none" if s["promised"] is None else f"{s['promised']:g}"
        orders, errs = [], []
        for p in precs:
            if i >= len(by_prec[p]):
                orders.append("-")
                errs.append("-")
                continue
            ss = by_prec[p][i]
            orders.append(_fmt(fitted_order(ss), ".2f") if ss.get("fit", True) else "-")
            e = [r["error"] if r.get("signed_error") is None else r["signed_error"] for r in ss["rows"]]
            errs.append(f"{_fmt(e[0])} -> {_fmt(e[-1])}" if e else "-")
        settings = ", ".join(f"{r['setting']:g}" for r in s["rows"])
        rows.append([s["label"], f"{s['knob']}: {settings}", prom, *orders, *errs,
                     span([_num(r["wall_s"]) for r in s["rows"]], ".3g"),
                     span([_num(r["particle_steps_per_s"]) for r in s["rows"]], ".3g")])
    return (f"Knob: {case.knob}. Promised: {case.promised}. Signed errors (measured / reference - 1) "
            f"where the case keeps the sign. Tables and plot: `accuracy/report_{name}.{{md,csv,png}}`.\n\n"
            + harness.markdown_table(head, rows))


def write_outputs(name: str, by_prec: dict, meta: dict, out_dir: str):
    """The case's files and its section of the results page."""
    write_case(name, by_prec, meta, out_dir)
    harness.write_section(PAGE, CASES[name].title, summary_markdown(name, by_prec), meta["command"],
                          meta["machine"], PAGE_TITLE, PAGE_INTRO, out=out_dir, date=meta["date"])


def main(argv=None):
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer settings, smaller grids")
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=None)
    ap.add_argument("--precision", default="f64", choices=list(PRECISIONS),
                    help="this process's precision (mixed, f32: normally the children of an f64 run)")
    ap.add_argument("--no-f32", action="store_true", help="skip the f32 child")
    ap.add_argument("--no-mixed", action="store_true", help="skip the mixed child")
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results[/quick])")
    ap.add_argument("--json-out", default=None, help="write the raw results as JSON here and stop")
    ap.add_argument("--rewrite", action="store_true",
                    help="run nothing: redraw the tables, plots and page sections from accuracy/report_*.json")
    args = ap.parse_args(argv)
    out_dir = args.out or str(harness.RESULTS / "quick" if args.quick else harness.RESULTS)
    if args.rewrite:
        import glob
        for path in sorted(glob.glob(os.path.join(out_dir, "accuracy", "report_*.json"))):
            with open(path) as fh:
                saved = json.load(fh)
            write_outputs(saved["case"], saved["results"], saved, out_dir)
            print("rewrote", saved["case"])
        return 0
    arch = harness.init(args.arch, args.precision, threads=args.threads)
    machine = harness.machine_line(arch, args.threads)

    def log(*a):
        print(*a, flush=True)

    res = run_cases(args.quick, args.precision, args.cases, log=log, threads=args.threads)
    if args.json_out:
        with open(args.json_out, "w") as fh:
            json.dump(_jsonable(res), fh)
        return 0
    results = [json.loads(json.dumps(_jsonable(res)))]
    for prec, skip in (("mixed", args.no_mixed), ("f32", args.no_f32)):
        child = child_names(prec, args.quick, args.cases)
        if not skip and args.precision == "f64" and child:
            results.append(run_subprocess(prec, args.quick, child, args.threads, args.arch,
                                          timeout=1800 if args.quick else 4 * 3600, log=log))
    for name in results[0]["cases"]:
        by_prec = case_results(results, name)
        meta = dict(date=harness.today(), machine=machine, command=harness.command("accuracy", argv),
                    compile_s={r["precision"]: r["compile_s"].get(name) for r in results if name in r["cases"]},
                    case_wall_s={r["precision"]: r["case_wall_s"].get(name) for r in results if name in r["cases"]})
        write_outputs(name, by_prec, meta, out_dir)
        for s in by_prec["f64"] if "f64" in by_prec else by_prec[args.precision]:
            print(f"{name:17s} {s['label']:45s} order {_fmt(fitted_order(s), '.2f')}")
    print(f"wrote {harness.page_path(PAGE, out_dir)} and {out_dir}/accuracy/report_*")
    return 0


if __name__ == "__main__":
    sys.exit(main())
