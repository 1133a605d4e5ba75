"""Accuracy report: each reference case's error against the knob that controls it, and its cost.

    python benchmarks/accuracy.py [--quick] [--cases NAME ...] [--no-f32] [--threads N]
                                  [--out DIR] [--results PATH | --results none]

For every registered case (``CASES``) the script runs the case at several settings of its
knob and records, per setting: the error against the case's reference, the wall seconds of
the work that produces it (compilation excluded: each case warms its Taichi objects up first
and reports that as `compile_s`) and, where beads exist, particle-steps per second. Each
case runs in f64 in this process and in f32 in a child process (Taichi's precision is fixed
per process by ti.init; the child is this script with ``--precision f32 --json-out FILE``).
The observed order of each error series is the least-squares slope of log(error) against
log(knob) over all its settings, signed so that a positive order means the error falls as the
knob refines; it is printed next to the order the method promises.

Writes, per case NAME: ``DIR/report_NAME.csv`` (every row), ``DIR/report_NAME.md`` (tables,
f64 and f32 side by side) and ``DIR/report_NAME.png`` (log-log error against wall seconds),
the raw results ``DIR/report_results.json`` (``--rewrite`` redraws everything from it);
and replaces the section "Accuracy report (benchmarks/accuracy.py)" of benchmarks/RESULTS.md
with a summary. DIR: benchmarks/accuracy (full) or benchmarks/accuracy/quick (--quick);
``--quick`` (fewer settings, smaller grids; what CI runs through
tests/validation/test_accuracy_quick.py) does not touch RESULTS.md unless --results names it.

Adding a case is one function: decorate ``def my_case(ctx) -> list[dict]`` with
``@register("name", title=..., knob=..., promised=...)``; it returns series made by
:func:`series` (rows of setting, error, wall_s, particle_steps_per_s and any extra columns)
and reads ``ctx.quick`` and ``ctx.precision`` to pick its settings. ``full_only=True`` leaves a
case out of quick mode (ten_cate, crater); ``f32_child=False`` leaves it out of the f32 child
(crater: its runs are subprocesses of the CLI, and its f32 point is one of its own series).
"""
from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _p in (ROOT, HERE, os.path.join(ROOT, "tests")):
    if _p not in sys.path:
        sys.path.insert(0, _p)
os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

from dpib_taichi import backend  # noqa: E402

OUT = os.path.join(HERE, "accuracy")
RESULTS = os.path.join(HERE, "RESULTS.md")
SECTION = "Accuracy report (benchmarks/accuracy.py)"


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
    f32_child: bool = True   # run in the f32 child at all (False: the case handles precision itself)


CASES: dict[str, Case] = {}


def register(name: str, title: str, knob: str, promised: str, notes: str = "", f32_quick: bool = True,
             full_only: bool = False, f32_child: bool = True):
    """Decorator: add ``func(ctx) -> list of series`` to CASES under name (report order = order
    of registration). f32_quick = False leaves the case out of the f32 child in quick mode (every
    new grid compiles the flow solver again, several seconds each without a warm cache);
    full_only = True leaves it out of quick mode altogether (run_cases skips it there);
    f32_child = False leaves it out of the f32 child in every mode."""
    def deco(func):
        CASES[name] = Case(name, title, knob, promised, func, notes, f32_quick, full_only, f32_child)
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
    return dict(label=label, knob=knob, refine=refine, promised=promised, rows=rows, unit=unit,
                fit=fit)


def fitted_order(s: dict) -> float:
    """Least-squares slope of log(error) against log(setting), positive when the error falls
    with refinement; nan with fewer than two finite positive errors."""
    pts = [(r["setting"], r["error"]) for r in s["rows"]
           if r["error"] is not None and math.isfinite(r["error"]) and r["error"] > 0]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    slope = float(np.polyfit(x, y, 1)[0])
    return -slope if s["refine"] == "up" else slope


def _sync():
    import taichi as ti
    ti.sync()


# ------------------------------------------------------------------ (a) binary collision
BC_R = 2.5e-4
BC_V = 0.1  # normal approach speed, m/s


def _collision(steps_per_tc: int, wall: bool, precision: str):
    """One head-on collision (Table-1 glass, no gravity) at dt = t_c / steps_per_tc.

    Returns dict(e, duration, t_c, steps, wall_s). The contact's start and end come from the
    free-flight asymptotes (the first two and the last two samples: straight flight, so the
    extrapolation to delta = 0 is exact), as in tests/validation/test_dem_collisions.py;
    e = -(v_n after)/(v_n before) from the last step's velocities.
    """
    from dem_helpers import GLASS, TABLE1, scene_from, started_model

    from dpib_taichi.scene import derived as dv
    R, v_n = BC_R, BC_V
    gap = 0.2 * v_n * 1e-4
    if wall:  # one bead onto the floor z-
        pos, vel, walls = [[0.002, 0.002, R + gap]], [[0.0, 0.0, -v_n]], ["z-"]
    else:
        pos = [[0.002 - R - gap, 0.002, 0.002], [0.002 + R + gap, 0.002, 0.002]]
        vel, walls = [[v_n / 2, 0.0, 0.0], [-v_n / 2, 0.0, 0.0]], []
    sc = scene_from(dict(size=[0.004] * 3, walls=walls, gravity=[0.0, 0.0, 0.0]),
                    dict(density=GLASS["density"], diameter=2 * R, positions=pos, velocities=vel),
                    dict(TABLE1), dict(end=1e-3, dem_steps_per_collision=steps_per_tc,
                                       precision=precision), name="binary_collision")
    m = started_model(sc)
    mass = dv.sphere_mass(2 * R, GLASS["density"])
    tc = (sc.law_pw if wall else sc.law_pp).t_c(mass if wall else mass / 2)
    n = int(3.0 * tc / m.dt) + 20
    keep = (0, 1, n - 2, n - 1)
    got = {}
    t0 = time.perf_counter()
    for s in range(n):
        m.step()
        if s in keep:
            a = m.dem.arrays()  # by pid (the memory order changes at each reorder)
            got[s] = (a["position"].astype(np.float64), a["velocity"].astype(np.float64))
    wall_s = time.perf_counter() - t0

    def delta(x):
        return R - x[0, 2] if wall else 2 * R - float(np.linalg.norm(x[1] - x[0]))

    d = {s: delta(got[s][0]) for s in keep}
    if not (d[n - 1] < 0 and d[n - 2] < 0 and d[0] < 0 and d[1] < 0):
        raise RuntimeError(f"collision at t_c/{steps_per_tc}: not in free flight at both ends ({d})")
    t = {s: m.dt * (s + 1) for s in keep}
    t_in = t[0] - d[0] / ((d[1] - d[0]) / m.dt)
    t_out = t[n - 1] - d[n - 1] / ((d[n - 1] - d[n - 2]) / m.dt)
    v = got[n - 1][1]
    v_after = v[0, 2] if wall else v[1, 0] - v[0, 0]
    return dict(e=-v_after / -v_n, duration=t_out - t_in, t_c=tc, steps=n, wall_s=wall_s,
                beads=1 if wall else 2, dt=m.dt)


@register("binary_collision", title="Binary collision (Table-1 glass, linear spring-dashpot)",
          knob="DEM steps per collision time t_c", promised="2 (e_n and t_c)",
          notes="Two 0.5 mm glass beads head on at 0.1 m/s (and one onto the floor), k_n = 100 N/m, "
                "e_n = 0.97, e_t = 0.33, mu = 0.1, no gravity. Reference: the analytic linear "
                "spring-dashpot (restitution exactly e_n, duration t_c). Promise: second order in "
                "dt (velocity Verlet with predicted dashpot velocities and the contact window "
                "integrated exactly; dpib_taichi/physics/dem/laws.py).")
def binary_collision(ctx: Context):
    settings = [10, 20, 50, 100, 200]
    t0 = time.perf_counter()
    _collision(20, False, ctx.precision)  # compile (bead-bead and bead-wall share the kernels)
    _collision(20, True, ctx.precision)
    ctx.compile_s["binary_collision"] = time.perf_counter() - t0
    out = []
    for wall, what in ((False, "bead-bead"), (True, "bead-wall")):
        e_rows, t_rows = [], []
        for N in settings:
            r = _collision(N, wall, ctx.precision)
            e_n = 0.97
            common = dict(setting=N, wall_s=r["wall_s"], steps=r["steps"], dt_s=r["dt"],
                          particle_steps_per_s=r["beads"] * r["steps"] / r["wall_s"])
            e_rows.append(dict(common, error=abs(r["e"] - e_n) / e_n, measured=r["e"], exact=e_n))
            t_rows.append(dict(common, error=abs(r["duration"] - r["t_c"]) / r["t_c"],
                               measured=r["duration"], exact=r["t_c"]))
            ctx.log(f"  {what} t_c/{N}: e_n err {e_rows[-1]['error']:.3e}, t_c err "
                    f"{t_rows[-1]['error']:.3e}, {r['wall_s']:.3f} s")
        out.append(series(f"e_n, {what}", "steps per t_c", "up", 2.0, e_rows))
        out.append(series(f"t_c, {what}", "steps per t_c", "up", 2.0, t_rows))
    return out


# ------------------------------------------------------------------ (b) Poisson, channel
@register("poisson", title="Poisson manufactured solution (pressure solver, MGPCG)",
          knob="cells per direction n (n^3 grid)", promised="2 (max and RMS error)",
          notes="benchmarks/poisson_accuracy.py: div(a grad p) = b with variable a, Neumann on five "
                "faces and p = 0 on z+, exact p = cos cos cos. 7-point finite volumes: second "
                "order (tests/validation/test_poisson.py). MGPCG to relative residual 1e-10 (f64) "
                "or 1e-4 (f32: its residual floor grows like n^2 u, 8e-5 at 64^3).")
def poisson(ctx: Context):
    import poisson_accuracy as pa

    from dpib_taichi.physics.fluid.pressure import SolverNotConverged
    f32 = ctx.precision == "f32"
    sizes = [8, 16, 32] if ctx.quick else ([8, 16, 32, 64] if f32 else [8, 16, 32, 64, 128])
    tol = 1e-4 if f32 else 1e-10
    dtype = backend.np_real()
    rows_max, rows_rms = [], []
    compile_s = 0.0
    for n in sizes:
        try:
            r = pa.run_one(n, "mgpcg", tol, dtype, max_iter=100)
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
          notes="benchmarks/flow_accuracy.py: body-force-driven channel from rest to 12 decay times "
                "at 0.9 of the viscous limit; reference the parabola; the error is the ghost-value "
                "no-slip wall, (h/L)^2 (tests/validation/test_flow.py). Wall seconds: the march "
                "(steps ~ n^2 at the viscous limit).", f32_quick=False)
def channel(ctx: Context):
    import flow_accuracy as fa
    sizes = [4, 8, 16] if ctx.quick else [4, 8, 16, 32, 64]
    rows = []
    compile_s = 0.0
    for n in sizes:
        r = fa.run_one(n, "mgpcg", 1e-10)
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
          knob="cell size h (mm) and pressure-solver tolerance", promised="none (closure comparison; "
          "bounded by 5%, issue 3); no tolerance dependence at steady state",
          notes="benchmarks/ergun_accuracy.py: 16,456 fixed 0.5 mm beads (lattice fill) in a 12 x 12 x "
                "48 mm box, air in through z-. Error: dP/L of the interior bed cells against Ergun at "
                "their eps (layer mean: the test's definition; core: the columns touching no side "
                "wall, at their own eps and superficial velocity). The model reproduces Ergun in the "
                "interior of a wide bed at every grid (the `interior` series, full mode: a 24 mm box, "
                "columns >= 2 cells from the side walls); what the 12 mm box measures is the "
                "channelling along the side walls (the lattice fill's wall gap), which does not "
                "vanish with h, so no order is promised. The pressure "
                "solve is for the increment p', which goes to zero at steady state, so the "
                "tolerance should not matter there. particle-steps/s here: beads x flow steps / wall "
                "s (fixed beads: no DEM work; each flow step spreads, interpolates and drags every "
                "bead once).", f32_quick=False)
def ergun(ctx: Context):
    import ergun_accuracy as ea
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
        cells = [int(round(L / (hmm * 1e-3))) for L in ea.BOX]
        t0 = time.perf_counter()
        # warm-up: 6 flow steps = 126 DEM steps, past the first bead reorder (every 100 steps)
        ea.run_one(cells, Us[0], tols[0], "mgpcg", end, flow_steps=6, precision=ctx.precision)
        compile_s += time.perf_counter() - t0
        for tol in tols:
            for U in Us:
                r = ea.run_one(cells, U, tol, "mgpcg", end, precision=ctx.precision)
                res[hmm, tol, U] = r
                ctx.log(f"  h={hmm} mm tol={tol:.0e} U={U}: err {r['rel_error']:+.3%}, core "
                        f"{r['rel_error_core']:+.3%}, steady after {r['steady_s']:.2f} s")
    ctx.compile_s["ergun"] = compile_s

    def row(hmm, tol, U, key, setting):
        r = res[hmm, tol, U]
        return dict(setting=setting, error=abs(r[key]), signed_error=r[key], wall_s=r["steady_s"],
                    run_wall_s=r["wall_s"], particle_steps_per_s=r["beads"] * r["flow_steps"] / r["wall_s"],
                    h_mm=hmm, tol=tol, U=U, eps=r[key.replace("rel_error", "eps")],
                    dPdL=r["dPdL"] if key == "rel_error" else r["dPdL_core"],
                    mean_iterations=r["mean_iterations"], flow_steps=r["flow_steps"],
                    steady_steps=r["steady_steps"], half_change=r["half_change"])
    out = []
    tight = tols[-1]
    for U in Us:
        for key, what in (("rel_error", "layer mean"), ("rel_error_core", "core")):
            out.append(series(f"{what}, U = {U:g} m/s, tightest tol, vs h", "h mm", "down", None,
                              [row(h, tight, U, key, h) for h in cells_mm], fit=True))
    finest = cells_mm[-1]
    for U in Us:
        out.append(series(f"layer mean, U = {U:g} m/s, h = {finest:g} mm, vs tol", "tol", "down", None,
                          [row(finest, t, U, "rel_error", t) for t in tols], fit=True))
    if not ctx.quick:
        # the same bed on a twice wider box: columns >= 2 cells from the side walls (ring 2) are
        # out of reach of the wall channel (RESULTS.md, Findings)
        wide, U = [0.024, 0.024, 0.048], 0.10
        rows = []
        for hmm in cells_mm:
            cells = [int(round(L / (hmm * 1e-3))) for L in wide]
            t0 = time.perf_counter()
            ea.run_one(cells, U, tight, "mgpcg", end, flow_steps=6, precision=ctx.precision, box=wide, ring=2)
            ctx.compile_s["ergun"] += time.perf_counter() - t0
            r = ea.run_one(cells, U, tight, "mgpcg", end, precision=ctx.precision, box=wide, ring=2)
            res["wide", hmm] = r
            rows.append(dict(setting=hmm, error=abs(r["rel_error_core"]), signed_error=r["rel_error_core"],
                             wall_s=r["steady_s"], run_wall_s=r["wall_s"],
                             particle_steps_per_s=r["beads"] * r["flow_steps"] / r["wall_s"], h_mm=hmm,
                             tol=tight, U=U, eps=r["eps_core"], dPdL=r["dPdL_core"], beads=r["beads"],
                             layer_mean_error=r["rel_error"], mean_iterations=r["mean_iterations"],
                             flow_steps=r["flow_steps"], steady_steps=r["steady_steps"],
                             half_change=r["half_change"]))
            ctx.log(f"  24 mm box, h={hmm} mm: interior err {r['rel_error_core']:+.3%}, layer mean "
                    f"{r['rel_error']:+.3%}, {r['beads']} beads, steady after {r['steady_s']:.2f} s")
        out.append(series(f"interior (>= 2 cells from the side walls), 24 mm box, U = {U:g} m/s, "
                          "tightest tol, vs h", "h mm", "down", None, rows, fit=True))
    return out


# ------------------------------------------------------------------ (d) IB drag, fixed sphere
def _f32_tolerance(tol: float, cells=None) -> float:
    """A pressure tolerance the f32 solve reaches: at least scene.load's F32_MIN_TOLERANCE, and
    with cells given its grid-size floor (scene.load.f32_min_tolerance)."""
    from dpib_taichi.scene.load import F32_MIN_TOLERANCE, f32_min_tolerance
    return max(tol, F32_MIN_TOLERANCE if cells is None else f32_min_tolerance(cells))


IB_RE = 50.0
IB_RD = 0.5


@register("ib_drag", title="Fixed sphere in uniform flow (immersed boundary) against Schiller-Naumann",
          knob="sphere diameter per cell D/h", promised="none (immersed boundary with a calibrated "
          "retraction r_d = 0.5: no clean order)",
          notes="tests/ib_drag_case.py set-up, run through benchmarks/ib_drag_accuracy.py (run_row, "
                "accuracy_series): a fixed sphere (D = 1 cm) at Re = 50 in a box 8 D x 8 D x 12.8 D "
                "(free-slip side walls, uniform inflow U through a plate 4 D upstream of the centre, "
                "open outflow), eps = 1, no beads, n_md = 3 forcing passes, markers retracted by "
                "r_d h = 0.5 h; started from uniform flow and marched 8 D/U at the explicit limit of "
                "flow_dt. The box is fixed in units of D, so D/h changes the resolution only. "
                "Reference: Schiller-Naumann, C_D = (24/Re)(1 + 0.15 Re^0.687) = 1.538, a correlation "
                "for the unbounded sphere (Clift, Grace & Weber's standard curve gives 1.574, 2.4% "
                "higher; the 8 D box and the inflow plate confine the flow, which raises C_D: "
                "benchmarks/ib_drag_accuracy.py --widths / --upstream measure it). Error: |C_D/C_SN - 1| "
                "of C_D = 2 F_z/(rho U^2 pi D^2/4) after the last step (signed_error keeps the sign). "
                "No order is promised: the retraction r_d was calibrated, it offsets the forcing "
                "kernel's thickening of the sphere by a fixed fraction of h, so the error is a "
                "difference of two resolution-dependent terms; the signed error can change sign "
                "along D/h (at Re = 50 it did between D/h 5 and 8 with the ib.py of commit 1de5d3b, +3.2% "
                "and -3.0%; the later full run in benchmarks/accuracy/ib_drag_re50.md is positive "
                "throughout, +12.9%, +8.9%, +3.0%, +2.5% at D/h 4, 5, 8, 10), so |error| is not "
                "monotone in general and the fitted order is no asymptotic rate. wall_s: the march after the "
                "first step (the first step, with the build and the Taichi compile of the new grid, "
                "is compile_s). Quick mode: D/h 4 and 5 only. f32 (full mode only): pressure tolerance 1e-5 "
                "(scene.load's F32_MIN_TOLERANCE; 1e-6 in f64).", f32_quick=False)
def ib_drag(ctx: Context):
    import ib_drag_accuracy as ia
    import ib_drag_case as case
    re, rd = IB_RE, IB_RD
    dhs = [4.0, 5.0] if ctx.quick else [4.0, 5.0, 8.0, 10.0]
    t_end, length = case.T_END[re], case.LENGTH[re]
    rows = []
    compile_s = 0.0
    tol = _f32_tolerance(1e-6) if ctx.precision == "f32" else 1e-6  # ib_drag_case.build's 1e-6
    build = case.build
    if tol != 1e-6:  # case.run has no tolerance argument: its build, with tol, for this case only
        case.build = lambda *a, **k: build(*a, **dict(k, tol=tol))
    try:
        for dh in dhs:
            r = ia.run_row(case, re, dh, rd, case.WIDTH, length, t_end, log=lambda *a: None)
            compile_s += r["first_s"]
            rows.append(r)
            ctx.log(f"  Re = {re:g}, D/h = {dh:g}: C_D = {r['cd']:.4f} (SN {r['cd_sn']:.4f}), error "
                    f"{r['error']:+.2%}, drift over the last D/U {r['drift_last_DU']:+.2%}, {r['steps']} "
                    f"steps, march {r['march_s']:.1f} s, first step {r['first_s']:.1f} s")
    finally:
        case.build = build
    ctx.compile_s["ib_drag"] = compile_s
    s = ia.accuracy_series(rows, rd)
    by_dh = {r["dh"]: r for r in rows}
    for row in s["rows"]:  # the run's other columns, for the CSV
        r = by_dh[row["setting"]]
        row.update(re=re, rd=rd, cd_sn=r["cd_sn"], error_clift=r["error_clift"], steps=r["steps"],
                   drift_last_DU=r["drift_last_DU"], slip=r["slip"], first_s=r["first_s"],
                   box=f"{case.WIDTH:g} x {case.WIDTH:g} x {length:g} D", t_end_DU=t_end, tol=tol)
    return [s]


# ------------------------------------------------------------------ (e) ten Cate settling sphere
TEN_CATE_DH = {5: (), 8: None}  # D/h -> scene overrides (None: tests/ten_cate_case.py FINE)


@register("ten_cate", title="Settling sphere against experiment (ten Cate et al. 2002, E2 and E4)",
          knob="sphere diameter per cell D/h", promised="none (comparison with an experiment; the "
          "issue's bounds: 10% at D/h = 5, 5% at D/h = 8)",
          notes="tests/ten_cate_case.py settle() (tests/validation/test_ten_cate.py has the set-up and "
                "the why): a nylon sphere (15 mm, 1120 kg/m^3) released from rest in silicone oil in a "
                "closed 100 x 100 x 160 mm tank, scenes/validation/ten_cate_E2.toml (Re 4.1) and "
                "ten_cate_E4.toml (Re 32), free intruder, immersed boundary (n_md = 3, r_d = 0.5). "
                "Reference: the measured peak settling velocity (PIV, ten Cate et al., Phys. Fluids 14 "
                "(2002) 4012): E2 0.953 x 0.05992 = 0.05710 m/s, E4 0.955 x 0.12839 = 0.12261 m/s. "
                "Error: |u_peak/u_exp - 1| with u_peak the largest downward speed sampled after every "
                "flow step (signed_error keeps the sign). D/h 5: the scenes' 34 x 34 x 54 grid (D/h_eff "
                "= 5.09, D over the geometric-mean cell size: the dh_eff column); 8: fluid.cells = "
                "[54, 54, 86] (8.09). An experiment has its own uncertainty and the model has a time "
                "error too (explicit coupling: 1.5% for E2 at the scene's flow step), so no order is "
                "promised; passed_peak says whether the speed had fallen again by the end time. "
                "wall_s: the whole run (model build from the cache included); compile_s: a 0.05 s "
                "warm-up run per grid. Full mode only. f32: time.precision = \"f32\" and fluid.tolerance = "
                "the grid's f32 floor, scene.load.f32_min_tolerance (5.8e-5 at D/h 5, 1.5e-4 at D/h 8; the "
                "scenes' 1e-6 is below it: with 1e-5 the closed tank's first solve stalled at 3.2e-5).", f32_quick=False, full_only=True)
def ten_cate(ctx: Context):
    import ten_cate_case as tc

    from dpib_taichi.scene.load import load_scene
    compile_s = 0.0
    out = []
    grids = {dh: (tc.FINE if ov is None else ov) for dh, ov in TEN_CATE_DH.items()}
    if ctx.precision == "f32":  # the scene as run (Taichi is f32 here); its 1e-6 is below the f32 floor
        cells = {5: (34, 34, 54), 8: (54, 54, 86)}  # the scenes' grid and tc.FINE
        grids = {dh: tuple(ov) + ('time.precision="f32"', f"fluid.tolerance={_f32_tolerance(1e-6, cells[dh])!r}")
                 for dh, ov in grids.items()}
    for dh, ov in grids.items():  # compile each grid once (model.build(reuse=True) keeps it)
        t0 = time.perf_counter()
        tc.settle("E2", tuple(ov) + ("time.end=0.05",))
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
CRATER_SCENE = os.path.join(ROOT, "scenes", "crater.toml")
CRATER_END = 0.06   # s: the intruder has stopped (t_stop ~ 20 ms after contact at 1 m/s)
CRATER_STEPS = [10, 20, 40]  # time.dem_steps_per_collision (20: the scene's default)
CRATER_CELLS = [12, 16]      # fluid.cells per direction (16: the scene's)
CRATER_TIMEOUT = 3 * 3600


def crater_point(out_dir: str, steps: int = 20, cells: int = 16, precision: str = "f64",
                 end: float = CRATER_END, threads=None, overrides=(), timeout=CRATER_TIMEOUT) -> dict:
    """One run of scenes/crater.toml through the CLI (a subprocess: its own Taichi precision),
    to end, written to out_dir/run.h5 and analysed with dpib_taichi.analysis.analyse_run.

    The [render] section cannot be removed by --set, so its interval is set beyond the end time
    (two frames, start and end; the renderer's time is hook time, not in wall_seconds); plots off,
    one snapshot at the end. The bed comes from the CLI's cache (dpib_taichi/bedcache.py; the
    first run of a new code version prepares it). Returns final_depth (m), t_stop (s from
    contact), wall_s (the run file's wall_seconds: stepping only), steps, beads,
    particle_steps_per_s (beads x steps / wall_seconds), compile_s, status and the summary.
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
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env=dict(os.environ, TI_SKIP_VERSION_CHECK="ON"))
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


@register("crater", title="Crater scene (README), self-convergence of final depth and stopping time",
          knob="DEM steps per collision time; gas cells per direction; float bits",
          promised="none asserted; self-convergence (a first-order-in-dt observable is expected once "
          "the contact-force integration error is below the bed's sensitivity)",
          notes="scenes/crater.toml: a 12 mm glass sphere at 1 m/s into the cached bed of about 47,000 "
                "1 mm glass beads (scenes/crater_bed.toml, prepared once by the CLI, "
                "dpib_taichi/bedcache.py) in still air, run to t = 0.06 s through `python -m dpib_taichi "
                "run` (one subprocess per point) and analysed with dpib_taichi.analysis.analyse_run: "
                "final depth (summary final_depth) and stopping time (t_stop, from contact). There is "
                "no reference solution: every error is relative to the finest run of its series, "
                "|x/x_ref - 1| (signed_error keeps the sign; the reference row has error None): "
                "time.dem_steps_per_collision 10 and 20 against 40 (16^3 gas cells, f64); fluid.cells "
                "12^3 against 16^3 (t_c/20, f64); time.precision f32 (setting 32) against f64 (64), "
                "t_c/20 and 16^3 (the scene's defaults; that run is shared by the three series; the f32 "
                "run's pressure tolerance is its default 1e-5, 1e-8 in f64, so that difference is in "
                "the f32 error too). So "
                "a small error says the observable has converged in that knob to within the error, "
                "not that it agrees with an experiment. wall_s: the run file's wall_seconds "
                "(stepping; compilation and the renderer's two frames excluded); "
                "particle_steps_per_s: beads x DEM steps / wall_seconds. Full mode only; the case "
                "sets its own precision (not run in the f32 child).",
          f32_quick=False, full_only=True, f32_child=False)
def crater(ctx: Context):
    runs = {}
    base = tempfile.mkdtemp(prefix="dpib_accuracy_crater_")
    plan = [(s, 16, "f64") for s in CRATER_STEPS] + [(20, c, "f64") for c in CRATER_CELLS if c != 16] \
        + [(20, 16, "f32")]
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
                               precision_run=k[2],
                               steps=r["steps"], beads=r["beads"], dt_s=r["dt"], compile_s=r["compile_s"],
                               status=r["status"]))
            out[q] = rr
        return out

    what = {"final_depth": "final depth", "t_stop": "stopping time"}
    by_steps = rows([(s, 16, "f64") for s in CRATER_STEPS], (max(CRATER_STEPS), 16, "f64"), lambda k: k[0])
    by_cells = rows([(20, c, "f64") for c in CRATER_CELLS], (20, max(CRATER_CELLS), "f64"), lambda k: k[1])
    by_prec = rows([(20, 16, "f32"), (20, 16, "f64")], (20, 16, "f64"), lambda k: 32 if k[2] == "f32" else 64)
    out = []
    for q in ("final_depth", "t_stop"):
        out.append(series(f"{what[q]} vs steps per t_c (against t_c/{max(CRATER_STEPS)})", "steps per t_c",
                          "up", None, by_steps[q]))
    for q in ("final_depth", "t_stop"):
        out.append(series(f"{what[q]} vs gas cells (against {max(CRATER_CELLS)}^3)", "cells per direction",
                          "up", None, by_cells[q]))
    for q in ("final_depth", "t_stop"):
        out.append(series(f"{what[q]}, f32 against f64", "float bits", "up", None, by_prec[q], fit=False))
    shutil.rmtree(base, ignore_errors=True)
    return out


# ------------------------------------------------------------------ running
def run_cases(quick: bool, precision: str, names=None, log=print, threads=None) -> dict:
    """Run the named cases (default: all) in this process at the current Taichi precision;
    returns {"precision", "quick", "compile_s", "cases": {name: [series, ...]}, "wall_s"}.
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


def f32_names(quick: bool, names=None) -> list:
    """The cases the f32 child runs: those with f32_child; in quick mode only those with
    f32_quick and not full_only. May be empty (then run no child: run_subprocess with no
    names runs every case)."""
    names = list(names or CASES)
    return [n for n in names if CASES[n].f32_child
            and (not quick or (CASES[n].f32_quick and not CASES[n].full_only))]


def run_subprocess(precision: str, quick: bool, names=None, threads=None, arch="cpu",
                   timeout=1800, log=print) -> dict:
    """The named cases in a child process at another precision (Taichi's is fixed per process)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "result.json")
        cmd = [sys.executable, os.path.abspath(__file__), "--precision", precision, "--json-out", path,
               "--arch", arch]
        if quick:
            cmd.append("--quick")
        if names:
            cmd += ["--cases", *names]
        if threads:
            cmd += ["--threads", str(threads)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              env=dict(os.environ, TI_SKIP_VERSION_CHECK="ON"))
        if proc.returncode != 0:
            raise RuntimeError(f"{precision} child failed (rc {proc.returncode}):\n{proc.stdout[-4000:]}\n"
                               f"{proc.stderr[-4000:]}")
        for line in proc.stdout.splitlines():
            log(line)
        with open(path) as fh:
            res = json.load(fh)
        res["process_s"] = time.perf_counter() - t0
        return res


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
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return format(v, spec)
    return str(v)


def summary_rows(results: list[dict]) -> list[dict]:
    """One row per (case, series): promised and fitted orders per precision, error and wall ranges."""
    rows = []
    by_prec = {r["precision"]: r for r in results}
    first = results[0]
    for name in first["cases"]:
        for i, s in enumerate(first["cases"][name]):
            row = dict(case=name, series=s["label"], knob=s["knob"], promised=s["promised"],
                       settings=[r["setting"] for r in s["rows"]])
            for prec, res in by_prec.items():
                ss = res["cases"].get(name)
                if ss is None or i >= len(ss):
                    continue
                s2 = ss[i]
                errs = [_num(r["error"]) for r in s2["rows"]]
                walls = [_num(r["wall_s"]) for r in s2["rows"]]
                row[f"order_{prec}"] = fitted_order(s2)
                row[f"errors_{prec}"] = errs
                row[f"walls_{prec}"] = walls
                row[f"pps_{prec}"] = [_num(r["particle_steps_per_s"]) for r in s2["rows"]]
            rows.append(row)
    return rows


def write_case(name: str, results: list[dict], out_dir: str):
    """report_NAME.csv, .md and .png for one case."""
    case = CASES[name]
    all_rows = []
    for res in results:
        for s in res["cases"].get(name, []):
            for r in s["rows"]:
                all_rows.append(dict(case=name, series=s["label"], knob=s["knob"], **r))
    keys = []
    for r in all_rows:
        keys += [k for k in r if k not in keys]
    with open(os.path.join(out_dir, f"report_{name}.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in all_rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})

    by_prec = {res["precision"]: res for res in results}
    precs = [p for p in ("f64", "f32") if p in by_prec and name in by_prec[p]["cases"]]
    lines = [f"# {case.title}\n", f"`benchmarks/accuracy.py`, case `{name}`. Knob: {case.knob}. "
             f"Promised order: {case.promised}.\n", case.notes + "\n"]
    for p in precs:
        c = by_prec[p]["compile_s"].get(name)
        if c is not None:
            lines.append(f"Compile / warm-up ({p}, excluded from the wall seconds): {c:.2f} s.  ")
    lines.append("\n")
    base = by_prec[precs[0]]["cases"][name]
    for i, s in enumerate(base):
        orders = ", ".join(f"{p} {fitted_order(by_prec[p]['cases'][name][i]):.2f}" for p in precs)
        prom = "none" if s["promised"] is None else f"{s['promised']:g}"
        lines.append(f"\n## {s['label']}\n\nFitted order ({orders}); promised {prom}.\n\n")
        head = f"| {s['knob']} |" + "".join(f" error {p} | wall s {p} | particle-steps/s {p} |" for p in precs)
        lines.append(head + "\n|---|" + "---|---|---|" * len(precs) + "\n")
        settings = []
        for p in precs:
            settings += [r["setting"] for r in by_prec[p]["cases"][name][i]["rows"] if r["setting"] not in settings]
        for x in sorted(settings, reverse=s["refine"] == "down"):
            cells = [_fmt(x, "g")]
            for p in precs:
                rr = next((r for r in by_prec[p]["cases"][name][i]["rows"] if r["setting"] == x), None)
                if rr is None:
                    cells += ["-", "-", "-"]
                else:
                    cells += [_fmt(rr["error"]), _fmt(rr["wall_s"], ".3f"),
                              _fmt(rr["particle_steps_per_s"], ".3g")]
            lines.append("| " + " | ".join(cells) + " |\n")
    with open(os.path.join(out_dir, f"report_{name}.md"), "w") as fh:
        fh.write("".join(lines))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    markers = "os^vDP*X"
    for i, s in enumerate(base):
        for p in precs:
            ss = by_prec[p]["cases"][name][i]
            pts = [(r["wall_s"], r["error"], r["setting"]) for r in ss["rows"]
                   if r["error"] and r["wall_s"] and math.isfinite(_num(r["error"])) and r["error"] > 0
                   and math.isfinite(_num(r["wall_s"])) and r["wall_s"] > 0]
            if not pts:
                continue
            ax.loglog([q[0] for q in pts], [q[1] for q in pts], marker=markers[i % len(markers)],
                      linestyle="-" if p == "f64" else "--", color=f"C{i}",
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
    fig.savefig(os.path.join(out_dir, f"report_{name}.png"), dpi=120)
    plt.close(fig)


def replace_section(path: str, title: str, body: str):
    """Replace the '## title' section of a markdown file (up to the next '## ' heading) with
    body, or append it; every other section is left byte for byte."""
    text = open(path).read() if os.path.exists(path) else ""
    lines = text.splitlines(keepends=True)
    head = f"## {title}"
    start = next((i for i, ln in enumerate(lines) if ln.rstrip("\n") == head), None)
    new = [head + "\n", "\n", body.rstrip("\n") + "\n"]
    if start is None:
        if lines and not lines[-1].endswith("\n"):
            lines[-1] += "\n"
        out = lines + (["\n"] if lines and lines[-1].strip() else []) + new
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        tail = lines[end:]
        out = lines[:start] + new + (["\n"] if tail else []) + tail
    with open(path, "w") as fh:
        fh.write("".join(out))


def _commit():
    try:
        rev = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return rev + (" + uncommitted changes" if dirty else "")
    except OSError:
        return "?"


def summary_markdown(results: list[dict], quick: bool, argv: list, total_s: float, out_dir: str,
                     date: str | None = None, commit: str | None = None, arch: str | None = None) -> str:
    rows = summary_rows(results)
    precs = [r["precision"] for r in results]
    rel = os.path.relpath(out_dir, ROOT)
    lines = [
        "    python " + " ".join(["benchmarks/accuracy.py", *argv]) + "\n\n",
        f"{date or datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, commit {commit or _commit()}; "
        f"{platform.processor() or platform.machine()}, `nproc` = {os.cpu_count()}, Python "
        f"{platform.python_version()}, Taichi on {arch or backend.arch_name()}; "
        f"{'quick' if quick else 'full'} mode, {total_s:.0f} s in all (compile included; "
        + ", ".join(f"{r['precision']}: {sum(r['case_wall_s'].values()):.0f} s of cases"
                    + (f", compile/warm-up {sum(r['compile_s'].values()):.0f} s" if r["compile_s"] else "")
                    for r in results)
        + f"). Tables and plots: `{rel}/report_<case>.{{csv,md,png}}`. "
        "Order: least-squares slope of log(error) against log(knob) over all settings, positive "
        "when the error falls as the knob refines. Wall seconds exclude compilation.\n\n",
        "| case | error | knob: settings | promised | order " + " | order ".join(precs)
        + "".join(f" | error {p} (coarsest -> finest)" for p in precs) + " | wall s " + precs[0]
        + " | particle-steps/s " + precs[0] + " |\n",
        "|---|---|---|---|" + "---|" * (2 * len(precs)) + "---|---|\n",
    ]

    def span(v, spec):
        v = [x for x in v if x is not None and math.isfinite(x)]
        return f"{_fmt(min(v), spec)} - {_fmt(max(v), spec)}" if v else "-"

    for r in rows:
        prom = "none" if r["promised"] is None else f"{r['promised']:g}"
        orders = " | ".join(_fmt(r.get(f"order_{p}"), ".2f") for p in precs)
        errs = ""
        for p in precs:
            e = [x for x in r.get(f"errors_{p}", [])]
            errs += f" | {_fmt(e[0]) if e else '-'} -> {_fmt(e[-1]) if e else '-'}"
        lines.append(f"| {r['case']} | {r['series']} | {r['knob']}: {', '.join(f'{x:g}' for x in r['settings'])} "
                     f"| {prom} | {orders}{errs} | {span(r.get(f'walls_{precs[0]}', []), '.3g')} "
                     f"| {span(r.get(f'pps_{precs[0]}', []), '.3g')} |\n")
    lines.append("\n" + FINDINGS + "\n")
    return "".join(lines)


# hand-written findings, reproduced in RESULTS.md with every regeneration (update with the numbers)
FINDINGS = """\
Findings (from the full run; numbers in the table above and in the per-case files):

- Binary collision: e_n and t_c errors fall at second order in f64 over t_c/10 ... t_c/200, as
  promised (fitted 1.9-2.0; the e_n fit includes t_c/10, which is slightly pre-asymptotic).
  In f32 the errors stop falling at about 1e-5 - 1e-4: a bead centre 2 mm from the origin is
  stored to 2.3e-10 m (one f32 ulp), 8e-5 of the largest overlap (2.9e-6 m at 0.1 m/s); near
  the top of the paper's 12 cm box the ulp is 7.5e-9 m, 30x more. f32 follows f64 only up to
  about t_c/20 here; below that it is rounding.
- Poisson and channel: second order to 3 digits in f64. In f32 the MGPCG relative residual
  cannot go below about n^2 x 2e-8 (1.3e-6 at 8^3, 8e-5 at 64^3), so f32 solves use tol 1e-4
  (1e-10 in f64) and 128^3 is not attempted in f32; the f32 errors still match f64 to
  ~2% at 64^3 because the discretisation error (5e-4) dominates.
- Sphere drag (`ib_drag`, Re 50, r_d 0.5, 8 D box, against Schiller-Naumann): +12.9%, +8.9%,
  +3.0%, +2.5% at D/h 4, 5, 8, 10; |error| falls monotonically (fitted slope 1.9, no order
  promised: the retraction is calibrated, and part of what is left is the box: with the
  measured confinement factor D/h 10 comes to +0.63%, "Immersed boundary" section). f32 equals
  f64 to 1e-5 relative (the discretisation dominates).
- ten Cate (`ten_cate`, peak settling speed against PIV): E2 +4.27% / +4.35% at D/h 5.09 / 8.09,
  E4 -1.04% / +2.46%; within issue 4's 10% at D/h 5 and 5% at D/h 8. E2's peak is converged in
  D/h to 0.1%, so its +4.3% is no spatial error (the explicit coupling's time error, about 1.5%
  for E2 at the scene's flow step, and the experiment's own uncertainty); E4's moves 3.5%
  between the grids. The fitted "orders" (-0.04, -1.83) only say |error| does not fall: none is
  promised for a comparison with an experiment. f32 equals f64 to 1e-5 relative, with the
  pressure tolerance at the grid's f32 floor (5.8e-5, 1.5e-4: scene.load.f32_min_tolerance; at
  1e-5 the closed tank's first f32 solve stalled at 3.2e-5).
- Ergun: no convergence order exists or is promised (closure comparison); every error in the
  12 mm box is within the issue's 5%. The layer-mean error grows as the cells get finer (-0.8%
  at 3 mm to -4.3% at 1.5 mm): the lattice fill leaves a gap at the side walls, so the wall
  columns hold less solid and carry more gas. The `core` error (-2.2% to -3.6%, left
  unexplained in issue 3) is the same wall channelling: in a 12 mm box no column is more than
  one cell from a wall column, and the beads' CIC stencils there reach into the faster wall
  channel. On a box twice as wide (24 x 24 x 48 mm, 68,850 beads, the `interior` series), the
  columns at least two cells from the side walls agree with Ergun to +0.20%, +0.34%, +0.10%
  at 3, 2, 1.5 mm: the coupled model reproduces Ergun in the bed's interior at every grid, and the
  12 mm numbers measure wall channelling, not a discretisation error. The pressure tolerance
  changes dP/L by < 1e-13 relative at steady state in f64 (the solve is for the increment p',
  which vanishes), so the tolerance series are flat (order 0) as expected; f32 gives the same
  dP/L to 4e-7.
"""


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer settings, smaller grids (CI)")
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=None)
    ap.add_argument("--precision", default="f64", choices=["f64", "f32"],
                    help="this process's precision (f32: normally the child of an f64 run)")
    ap.add_argument("--no-f32", action="store_true", help="skip the f32 child")
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="output folder (default benchmarks/accuracy[/quick])")
    ap.add_argument("--results", default=None,
                    help="markdown file whose section to replace ('none': no file; default "
                         "benchmarks/RESULTS.md, or none with --quick)")
    ap.add_argument("--json-out", default=None, help="write the raw results as JSON here and stop")
    ap.add_argument("--rewrite", action="store_true",
                    help="run nothing: rewrite the tables, plots and summary from DIR/report_results.json")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    out_dir = args.out or (os.path.join(OUT, "quick") if args.quick else OUT)
    raw = os.path.join(out_dir, "report_results.json")
    if args.rewrite:
        with open(raw) as fh:
            saved = json.load(fh)
        results, total, argv = saved["results"], saved["total_s"], saved["argv"]
        stamp = dict(date=saved["date"].replace("T", " "), commit=saved["commit"], arch=saved["arch"])
        args.quick = "--quick" in argv
    else:
        backend.init(args.arch, args.precision, threads=args.threads)
        res = run_cases(args.quick, args.precision, args.cases, log=lambda *a: print(*a, flush=True),
                        threads=args.threads)
        if args.json_out:
            with open(args.json_out, "w") as fh:
                json.dump(_jsonable(res), fh)
            return 0
        results = [json.loads(json.dumps(_jsonable(res)))]
        child = f32_names(args.quick, args.cases)
        if not args.no_f32 and args.precision == "f64" and child:
            # full mode: ib_drag and ten_cate alone take 15-20 min per precision on 2 cores
            os.makedirs(out_dir, exist_ok=True)
            with open(raw + ".f64", "w") as fh:  # kept if the child fails
                json.dump(dict(results=results, argv=argv, arch=backend.arch_name(), commit=_commit()), fh)
            results.append(run_subprocess("f32", args.quick, child, args.threads, args.arch,
                                          timeout=1800 if args.quick else 4 * 3600,
                                          log=lambda *a: print(*a, flush=True)))
        total = time.perf_counter() - t_start
        stamp = {}
        os.makedirs(out_dir, exist_ok=True)
        with open(raw, "w") as fh:
            json.dump(dict(results=results, total_s=total, argv=argv, arch=backend.arch_name(),
                           date=datetime.datetime.now().isoformat(timespec="minutes"), commit=_commit()), fh)
    for name in results[0]["cases"]:
        write_case(name, results, out_dir)
    for r in summary_rows(results):
        prom = "none" if r["promised"] is None else f"{r['promised']:g}"
        print(f"{r['case']:17s} {r['series']:45s} promised {prom:5s} "
              + "  ".join(f"{p} {_fmt(r.get(f'order_{p}'), '.2f')}" for p in ("f64", "f32")))
    results_md = args.results if args.results is not None else ("none" if args.quick else RESULTS)
    if results_md != "none":
        replace_section(results_md, SECTION, summary_markdown(results, args.quick, argv, total, out_dir, **stamp))
        print("updated", results_md)
    print(f"wrote {out_dir}/report_*.{{csv,md,png}} in {total:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
