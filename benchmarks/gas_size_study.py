"""The gas-effect study: does the gas matter more as the beads and the intruder shrink together?

    python -m benchmarks.gas_size_study run    [--out runs/gas_size] [--sizes 1mm 05mm 025mm] [--jobs 2]
    python -m benchmarks.gas_size_study report [--out runs/gas_size] [--results DIR] [--measured TEXT]

The scenes are scenes/study/gas_size/ (its README has the design): the same impact in units of
the bead diameter d at d = 1, 0.5 and 0.25 mm (sphere D = 12 d, box 48 d, bed 36 d deep, gas
cells of 3 d, the paper's dimensionless contact stiffness), each bed prepared by fluidising and
de-fluidising, each impact at v0 = 0.5, 1, 2 and 3 m/s with gas (impact_*.toml) and without
(nogas_*.toml, the same bed). A control per size: the run without gas at 3 m/s once more with
v0 larger by one part in a million (the same bed): how far two runs differ with no gas
difference between them, the scale against which the gas's total effect is read.

``run`` runs every point, ``--jobs`` at a time, each with ``cores / jobs`` threads, into
``OUT/<size>/<gas|nogas|control>/v=<v0>/`` (the sizes taking turns: :func:`points`); the first
run of a size prepares its bed into the bed cache, and the others of that size wait for it
(:func:`dpib_taichi.runner.ensure_bed`). It is resumable as ``dpib sweep`` is (the same
planning, :func:`dpib_taichi.sweep.plan_point`): finished points are skipped, stopped ones
continue from their checkpoint, failed ones run again, and a stopped bed preparation continues. ``report`` reads the run files present and writes the
figures (benchmarks/results/gas_size/*.png: Figs. 9/10, 11, 6/7 and the summary) and the
results page gas_size.md (a table per size, the study's cost). Analysis:
:mod:`dpib_taichi.analysis.gas_effect`.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from benchmarks import harness

ROOT = harness.ROOT
SCENES = ROOT / "scenes" / "study" / "gas_size"
SIZES = {"1mm": 1e-3, "05mm": 5e-4, "025mm": 2.5e-4}   # label: bead diameter d, m
LABELS = {"1mm": "d = 1 mm, D = 12 mm", "05mm": "d = 0.5 mm, D = 6 mm", "025mm": "d = 0.25 mm, D = 3 mm"}
SPEEDS = (0.5, 1.0, 2.0, 3.0)
CONTROL_V = 3.000003          # the control: 3 m/s (1 + 1e-6), without gas
FIG11_SPEEDS = SPEEDS[-3:]    # the three fastest, as the paper's Fig. 11
PAGE_TITLE = "Gas effect against system size"
PAGE_INTRO = ("The study of scenes/study/gas_size (its README has the design): one impact at three sizes, "
              "d = 1, 0.5 and 0.25 mm beads with a D = 12 d glass sphere, the box, the bed, the gas grid "
              "and the dimensionless contact stiffness the same in units of d; impact speeds 0.5, 1, 2 and "
              "3 m/s, each with gas and without it on the same prepared bed, and per size a control: the "
              "run without gas at 3 m/s again with v0 larger by one part in a million. The tables below "
              "hold the runs that have finished (`python -m benchmarks.gas_size_study report`); "
              "\"What it shows\" reads them.")


def scene(size: str, kind: str) -> Path:
    return SCENES / (f"impact_{size}.toml" if kind == "gas" else f"nogas_{size}.toml")


def points(sizes) -> list:
    """(size, kind, v0) of every run. The sizes take turns, so that the first runs at a time are
    of different sizes (each prepares its own bed if it is not in the cache yet, while a second
    run of a size waits for the bed); within a size the pairs with and without gas come
    together, the fastest first (the largest gas effect in the paper), the control after 2 m/s."""
    order = [("gas", 3.0), ("nogas", 3.0), ("gas", 1.0), ("nogas", 1.0), ("gas", 2.0), ("nogas", 2.0),
             ("control", CONTROL_V), ("gas", 0.5), ("nogas", 0.5)]
    assert sorted(v for k, v in order if k == "gas") == sorted(SPEEDS)
    return [(size, kind, v) for kind, v in order for size in sizes]


def bed_file(size: str) -> str:
    """The cached bed.h5 of the size's bed scene (bedcache.bed_path; it may not exist yet)."""
    from dpib_taichi import bedcache
    from dpib_taichi.scene.load import load_scene
    return bedcache.bed_path(load_scene(str(SCENES / f"bed_{size}.toml")))


def folder(out: Path, size: str, kind: str, v0: float) -> Path:
    return out / size / kind / f"v={v0:.7g}"


# ----------------------------------------------------------------------------- run
def run(out: Path, sizes, jobs: int, log=print) -> int:
    from dpib_taichi import sweep
    from dpib_taichi.scene.load import load_scene
    cores = os.cpu_count() or 1
    threads = max(1, cores // jobs)
    t0 = time.perf_counter()
    tasks = []
    for i, (size, kind, v0) in enumerate(points(sizes)):
        where = folder(out, size, kind, v0)
        over = [f"intruder.velocity={v0!r}"]
        sc = load_scene(str(scene(size, kind)), over, place=False)
        action, note, problem = sweep.plan_point(sc, str(where / "run.h5"), force=False)
        if problem:
            raise SystemExit(problem)
        if action == "skip":
            continue
        where.mkdir(parents=True, exist_ok=True)
        log(f"{size} {kind} v0 = {v0:.7g}: {action}" + (f" ({note})" if note else ""))
        tasks.append(dict(index=i, scene=str(scene(size, kind)), folder=str(where.resolve()), overrides=over,
                          action=action, arch="cpu", threads=threads, cwd=str(ROOT)))

    def report(res):
        p = points(sizes)[res["index"]]
        log(f"{p[0]} {p[1]} v0 = {p[2]:.7g}: exit {res['returncode']} after {res['seconds']:.0f} s"
            + (f" ({res['message']})" if res.get("message") else ""))

    results = sweep.run_local(tasks, jobs, report)
    log(f"this invocation: {time.perf_counter() - t0:.0f} s of wall time, {len(results)} runs")
    return 0 if all(r["returncode"] == 0 for r in results.values()) else 3


# ----------------------------------------------------------------------------- report
def _load_size(out: Path, size: str):
    from dpib_taichi.analysis import gas_effect as ge
    runs = {"gas": {}, "nogas": {}, "control": {}}
    for kind in runs:
        for v0 in (SPEEDS if kind != "control" else (CONTROL_V,)):
            p = folder(out, size, kind, v0) / "run.h5"
            if p.exists():
                import h5py
                with h5py.File(p, "r") as f:
                    done = str(f.attrs.get("status", "")) == "finished"
                if done:
                    runs[kind][v0] = ge.load(p)
    return runs


def _cost(out: Path, sizes) -> tuple[list, float]:
    """Per size: runs, stepping + compile seconds of the run files, and the bed's; the total."""
    import h5py

    rows, total = [], 0.0
    for size in sizes:
        n, secs = 0, 0.0
        for kind, v0 in [(k, v) for k in ("gas", "nogas") for v in SPEEDS] + [("control", CONTROL_V)]:
            p = folder(out, size, kind, v0) / "run.h5"
            if p.exists():
                with h5py.File(p, "r") as f:
                    if str(f.attrs.get("status", "")) == "finished":
                        n += 1
                        secs += float(f.attrs["wall_seconds"]) + float(f.attrs["compile_seconds"])
        bed = bed_file(size)
        bed_s = math.nan
        run = os.path.join(os.path.dirname(bed), "run.h5")
        if os.path.exists(run):
            with h5py.File(run, "r") as f:
                bed_s = float(f.attrs["wall_seconds"]) + float(f.attrs["compile_seconds"])
                threads = int(f.attrs.get("threads", 0))
        rows.append((size, n, secs, bed_s, threads if os.path.exists(run) else 0))
        total += secs + (0.0 if math.isnan(bed_s) else bed_s)
    return rows, total


REGIME_V = 3.0        # the run whose snapshot shows the drag regime
REGIME_SNAPSHOT = 1   # its second snapshot: the same step (2696) at every size, mid-penetration


def _regime_section(out: Path, sizes, tables) -> str:
    """Bed and drag regime per size (gas_effect module docstring): the bed's solid fraction and
    Kozeny-Carman factor K, the growth of the impulse-weighted ratio from the size above that
    Darcy drag gives at those K (2 K_above / K: the gas force at a given slip goes as
    1 / (K d^2), the contact force as d^2), the measured growth, and the drag regime near the
    sphere in one snapshot of the 3 m/s run with gas."""
    import h5py

    from dpib_taichi.analysis import gas_effect as ge
    from dpib_taichi.scene.load import load_scene
    fmt = harness.fmt
    rows, prev = [], None
    for s in sizes:
        with h5py.File(bed_file(s), "r") as f:
            phi = float(f.attrs["solid_fraction"])
        K = ge.kozeny(phi)
        imp = {row["v0"]: row["ratio_impulse"] for row in tables[s]}
        run = folder(out, s, "gas", REGIME_V)
        snaps = sorted((run / "snapshots").glob("*.h5")) if (run / "snapshots").exists() else []
        reg = None
        if len(snaps) > REGIME_SNAPSHOT and REGIME_V in imp:
            sc = load_scene(str(scene(s, "gas")), place=False)
            reg = ge.drag_regime(snaps[REGIME_SNAPSHOT], float(sc.derived["d_mean"]), sc.data["fluid"]["density"],
                                 sc.data["fluid"]["viscosity"], sc.data["domain"]["size"])
        darcy = measured = math.nan
        if prev is not None:
            darcy = 2.0 * prev[0] / K
            if REGIME_V in imp and REGIME_V in prev[1]:
                measured = imp[REGIME_V] / prev[1][REGIME_V]
        rows.append([LABELS[s], fmt(phi, ".3f"), fmt(K, ".4f"), fmt(darcy, ".2f"), fmt(measured, ".2f"),
                     "-" if reg is None else f"{1e3 * reg['time']:.1f}",
                     "-" if reg is None else fmt(reg["slip"], ".3f"), "-" if reg is None else fmt(reg["re_p"], ".2f"),
                     "-" if reg is None else fmt(100 * reg["inertial"], ".1f")])
        prev = (K, imp)
    return ("### Bed and drag regime\n\n"
            "Darcy growth: 2 K_above / K, the growth of the impulse-weighted F_gas/F_contact from the size "
            "above if the gas force at a given slip went as 1 / (K d^2) and the contact force as d^2 "
            f"(K = (1 - phi)^3 / phi^2 of the prepared bed). Measured: the same growth at {REGIME_V:g} m/s. "
            f"Near the sphere: the {REGIME_V:g} m/s run with gas, its snapshot {REGIME_SNAPSHOT} (the same step at "
            "every size), gas cells of voidage below 0.8 within a diameter of the sphere's surface "
            "(analysis.gas_effect.drag_regime).\n\n"
            + harness.markdown_table(
                ["size", "bed solid fraction", "K", "Darcy growth", "measured growth", "snapshot t (ms)",
                 "mean slip near the sphere (m/s)", "mean Re_p", "Ergun inertial / viscous (%)"], rows))


def _spread(row: dict) -> str:
    """The Fig. 11 ratio's median (10-90% range), "-" without a pair."""
    if not math.isfinite(row["R_median"]):
        return "-"
    return f"{row['R_median']:.2f} ({row['R_p10']:.2f}-{row['R_p90']:.2f})"


def report(out: Path, results: Path, measured: str, argv, log=print) -> int:
    from dpib_taichi.analysis import gas_effect as ge
    fmt = harness.fmt
    sizes = [s for s in SIZES if (out / s).exists()]
    if not sizes:
        raise SystemExit(f"{out}: no runs of the study (run `python -m benchmarks.gas_size_study run` first)")
    figdir = results / "gas_size"
    figdir.mkdir(parents=True, exist_ok=True)
    loaded = {s: _load_size(out, s) for s in sizes}
    tables, direct, total, control, stop = {}, {}, {}, {}, {}
    body = []
    for s in sizes:
        r = loaded[s]
        table = [ge.pair_row(v, r["gas"].get(v), r["nogas"].get(v)) for v in SPEEDS
                 if v in r["gas"] or v in r["nogas"]]
        tables[s] = table
        any_run = next(iter(list(r["gas"].values()) + list(r["nogas"].values())), None)
        if any_run is not None:
            stop[LABELS[s]] = (any_run.diameter, any_run.data.gravity, table)
        direct[LABELS[s]] = r["gas"]
        total[LABELS[s]] = {v: (r["gas"][v], r["nogas"][v]) for v in FIG11_SPEEDS if v in r["gas"] and v in r["nogas"]}
        if 3.0 in r["nogas"] and CONTROL_V in r["control"]:
            control[LABELS[s]] = (r["control"][CONTROL_V], r["nogas"][3.0])
        rows = []
        for row in table:
            rows.append([fmt(row["v0"], "g"), fmt(100 * row["ratio_peak"], ".2f"), fmt(100 * row["ratio_impulse"], ".3f"),
                         fmt(1e3 * row["depth_gas"], ".2f"), fmt(1e3 * row["depth_nogas"], ".2f"),
                         fmt(1e3 * row["depth_change"], "+.2f"),
                         fmt(1e3 * row["t_stop_gas"], ".1f"), fmt(1e3 * row["t_stop_nogas"], ".1f"),
                         fmt(1e3 * row["t_stop_change"], "+.1f"),
                         _spread(row), fmt(row["R_impulse"], ".3f"), fmt(row["clearance"], ".2f")])
        if LABELS[s] in control:
            c, n = control[LABELS[s]]
            cr = ge.pair_row(3.0, c, n)
            rows.append([f"control: {CONTROL_V:g} against 3, both without gas", "-", "-",
                         fmt(1e3 * ge.stop_depth(c), ".2f"), fmt(1e3 * ge.stop_depth(n), ".2f"),
                         fmt(1e3 * (ge.stop_depth(c) - ge.stop_depth(n)), "+.2f"),
                         fmt(1e3 * c.k.t_stop, ".1f"), fmt(1e3 * n.k.t_stop, ".1f"),
                         fmt(1e3 * (c.k.t_stop - n.k.t_stop), "+.1f"),
                         _spread(cr), fmt(cr["R_impulse"], ".3f"), fmt(cr["clearance"], ".2f")])
        body.append(f"### {LABELS[s]}\n")
        body.append(harness.markdown_table(
            ["v0 (m/s)", "peak F_gas/F_contact (%)", "impulse F_gas/F_contact (%)", "depth gas (mm)",
             "depth no gas (mm)", "depth change (mm)", "t_stop gas (ms)", "t_stop no gas (ms)",
             "t_stop change (ms)", "Fig. 11 ratio, median (10-90%)", "Fig. 11 impulse ratio",
             "floor clearance at the stop (D)"], rows))
    body.append(_regime_section(out, sizes, tables))
    figs = [ge.figure_direct(direct, figdir / "direct_ratio.png"),
            ge.figure_total(total, figdir / "total_ratio.png", control=control),
            ge.figure_stop_depth(stop, figdir / "stop_depth.png"),
            ge.figure_summary(stop, figdir / "summary.png")]
    cost, total_s = _cost(out, sizes)
    body.append("### Cost\n")
    body.append(harness.markdown_table(
        ["size", "finished runs", "runs: stepping + compile (s)", "bed preparation (s)", "bed threads"],
        [[s, n, f"{secs:.0f}", fmt(b, ".0f"), t or "-"] for s, n, secs, b, t in cost]))
    body.append(f"\nSum of the run files' stepping and compile seconds: {total_s:.0f} s "
                f"({total_s / 3600:.2f} h of one process at a time; the study ran 2 at a time, one thread "
                "each).\n")
    body.append("\nFigures (benchmarks/results/gas_size/): " + ", ".join(f"`{p.name}`" for p in figs) + ".\n")
    cmd = harness.command("gas_size_study", argv)
    path = harness.write_section("gas_size", "Runs", "\n".join(body), cmd, f"runs measured on {measured}",
                                 PAGE_TITLE, PAGE_INTRO, out=results)
    log(f"wrote {path} and {len(figs)} figures in {figdir}")
    return 0


def main(argv=None) -> int:
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("run", "report"))
    ap.add_argument("--out", default="runs/gas_size", help="the study's run folders (default runs/gas_size)")
    ap.add_argument("--sizes", nargs="+", choices=list(SIZES), default=list(SIZES))
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2), cores / jobs threads each")
    ap.add_argument("--results", default=str(harness.RESULTS), help="the results folder")
    ap.add_argument("--measured", default=None, help="the machine that ran the runs (default: this one)")
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    if args.mode == "run":
        return run(out, args.sizes, args.jobs)
    return report(out, Path(args.results), args.measured or harness.machine_line("x64"), argv)


if __name__ == "__main__":
    sys.exit(main())
