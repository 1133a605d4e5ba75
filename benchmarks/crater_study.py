"""The laptop-scale crater study: impact speeds, gas against no gas, contact stiffness.

    python -m benchmarks.crater_study [--out runs/crater_study] [--jobs 1] [--quick]
    python -m benchmarks.crater_study --deep [--out runs/crater_study]
    python -m benchmarks.crater_study --report SWEEP_DIR ... [--measured TEXT]
    python -m benchmarks.crater_study --table RUN_DIR ... [--measured TEXT]
    (each with [--results DIR]: the results folder, default benchmarks/results; --measured: the
    machine that ran the runs, which their run files do not record)

Sweeps (each a `dpib sweep`, so finished points are skipped when run again):
  speeds     scenes/crater.toml with intruder.velocity = 0.5, 1.0, 1.5, 2.0 m/s (gas)
  nogas      the same speeds without the [fluid] section (the gas's share of the stopping)
  stiffness  contact.k_n = 100, 200, 400, 800 N/m at 2 m/s, the DEM step following t_c (t_c/20)
--quick runs two stiffnesses only (100 and 400 N/m).
--deep runs the speed sweep of scenes/study/crater_deep.toml instead: a bed 3 D deep with
k_n = 400 N/m (with 1 mm beads twice the paper's dimensionless stiffness k_n / (rho_p d v0^2);
scenes/study/gas_size has the paper's), about 4x the README scene's
time per point.
--precision runs the README scene in f64 and in mixed precision (time.precision), each from five
impact speeds 1e-4 m/s apart (0.9998 to 1.0002 m/s: a change far below the scatter it shows, which
the bed's contacts amplify into a different run on the same bed), and compares the two precisions' final depth
and stopping time against the run-to-run scatter those starts show (the mixed-precision check of
the accuracy report's crater case).
--report SWEEP_DIR ... checks the trends on the finished points of speed sweeps already run.
--table RUN_DIR ... tabulates single runs (each RUN_DIR holds a run.h5 of scenes/crater.toml or
a --set variant; the row label is the folder name).

Trend checks (on a speed sweep): final depth rising and concave in v0; stopping time falling
with v0 from about 1 m/s; the intruder at rest (|v| < 1 cm/s) before the end and above the
floor; gas-to-contact impulse ratio below 10%. Penetration-depth estimates beside the measured
depth: the Katsuragi & Durian (2007) fit of a + g = v^2/d1 + k|z|/m over the penetration (d1,
k) and the depth it predicts from v0 (a self-consistency check of the fit, not an independent
prediction), and Uehara et al. (2003), d = 0.14/mu (rho_b/rho_bulk)^(1/2) D^(2/3) (h + d)^(1/3)
with mu = tan(repose) = 0.45 for glass beads (their 0.40-0.50) and the bulk density phi rho_p
(phi = 0.618, the README bed's measured solid fraction). Every mode writes its table into a
section of the results page crater.md.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks import harness

ROOT = harness.ROOT
SCENE = ROOT / "scenes" / "crater.toml"
DEEP = ROOT / "scenes" / "study" / "crater_deep.toml"
MU_REPOSE, PHI = 0.45, 0.618
PAGE_TITLE = "Crater at laptop scale"
PAGE_INTRO = ("The README's crater scene (scenes/crater.toml: a 12 mm glass sphere into a bed of about "
              "47,000 1 mm glass beads in still air) and its variants, on a laptop-sized CPU.")


def nogas_scene(tmp: Path) -> Path:
    """scenes/crater.toml without its [fluid] section (its bed path made absolute)."""
    from dpib_taichi.scene import toml_text
    data = toml_text.loads(SCENE.read_text())
    data.pop("fluid")
    data["name"] = "crater_nogas"
    data["particles"]["prepare"] = str(ROOT / "scenes" / "crater_bed.toml")
    path = tmp / "crater_nogas.toml"
    path.write_text(toml_text.dumps(data))
    return path


def sweep(scene: Path, out: Path, params: list, sets: list, jobs: int) -> list[dict]:
    cmd = [sys.executable, "-m", "dpib_taichi", "sweep", str(scene), "--out", str(out), "--jobs", str(jobs)]
    for p in params:
        cmd += ["--param", p]
    for s in sets:
        cmd += ["--set", s]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=False)
    with open(out / "summary.csv") as fh:
        return list(csv.DictReader(fh))


def num(row, key):
    try:
        return float(row[key])
    except (KeyError, ValueError, TypeError):
        return math.nan


def trend_report(rows) -> str:
    """The trend checks on a speed sweep's summary rows (sorted by v0): final depth rising with
    v0 and concave in v0 (every second divided difference negative), stopping time falling with
    v0 from about 1 m/s on, the intruder at rest (|v| < 1 cm/s) before the end and above the
    floor, the gas-to-contact impulse ratio below 10%. Returns markdown."""
    rows = sorted(rows, key=lambda r: abs(num(r, "v0")))
    v = [abs(num(r, "v0")) for r in rows]
    d = [num(r, "final_depth") for r in rows]
    ts = [num(r, "t_stop") for r in rows]
    table, clear = [], []
    for r, vi, di, ti in zip(rows, v, d, ts):
        c = num(r, "bed_surface") - di  # the sphere's bottom above the floor
        clear.append(c)
        table.append([f"{vi:.2f}", r.get("status", ""), f"{1e3 * di:.2f}", f"{1e3 * ti:.1f}",
                      f"{1e3 * num(r, 't_rest'):.1f}", f"{1e3 * c:.1f}", f"{num(r, 'impulse_ratio'):.3g}",
                      f"{num(r, 'max_overlap'):.3f}", f"{num(r, 'wall_seconds'):.0f}"])
    slopes = [(d[i + 1] - d[i]) / (v[i + 1] - v[i]) for i in range(len(v) - 1)]
    curv = [(slopes[i + 1] - slopes[i]) / (0.5 * (v[i + 2] - v[i])) for i in range(len(slopes) - 1)]
    fast = [i for i in range(len(v)) if v[i] >= 0.95]
    checks = [
        ("final depth rises with v0", len(slopes) >= 1 and all(x > 0 for x in slopes),
         ", ".join(f"{1e3 * x:.2f}" for x in slopes) + " mm per m/s"),
        ("final depth concave in v0", len(curv) >= 1 and all(x < 0 for x in curv),
         ", ".join(f"{1e3 * x:.2f}" for x in curv) + " mm per (m/s)^2"),
        ("t_stop falls with v0 from 1 m/s", len(fast) >= 2 and all(ts[j] > ts[k] for j, k in itertools.pairwise(fast)),
         ", ".join(f"{1e3 * ts[i]:.1f}" for i in fast) + " ms"),
        ("at rest before the end", all(math.isfinite(num(r, "t_rest")) for r in rows), ""),
        ("above the floor", all(c > 0 for c in clear), f"least clearance {1e3 * min(clear):.1f} mm"),
        ("gas/contact impulse < 10%", all(num(r, "impulse_ratio") < 0.1 for r in rows),
         f"largest {max(num(r, 'impulse_ratio') for r in rows):.3g}"),
    ]
    return (harness.markdown_table(["v0 (m/s)", "status", "final depth (mm)", "t_stop (ms)", "at rest from (ms)",
                                    "floor clearance (mm)", "gas/contact impulse", "max overlap (d)", "wall s"], table)
            + "\n" + harness.markdown_table(["trend", "holds", "values"],
                                            [[n, "yes" if ok else "NO", val] for n, ok, val in checks]))


def run_row(folder: Path) -> list:
    """One row of the runs table from folder/run.h5."""
    import h5py
    import numpy as np

    from dpib_taichi.analysis import (
        analyse_run,
        fit_kd,
        kd_penetration_depth,
        uehara_depth,
    )
    k, s = analyse_run(folder / "run.h5")
    with h5py.File(folder / "run.h5", "r") as f:
        wall = float(f.attrs["wall_seconds"])
        ovl = float(np.max(f["series"]["max_overlap"][...]))
        status = str(f.attrs["status"])
    v0 = abs(s["v0"])
    try:
        fit = fit_kd(k.t, k.z, k.v, k.a_plus_g, k.mass)
        kd = [f"{1e3 * fit.d1:.1f}", f"{fit.k:.3g}", f"{1e3 * kd_penetration_depth(v0, fit.d1, fit.k, k.mass):.2f}"]
    except Exception as exc:  # noqa: BLE001 - reported in the table
        kd = ["-", "-", f"fit failed: {exc}"]
    ue = uehara_depth(v0, 2 * k.radius, k.mass / (math.pi / 6 * (2 * k.radius) ** 3), PHI * 2500.0, MU_REPOSE)
    rest = "yes" if math.isfinite(s["t_rest"]) else "no"
    return [folder.name, status.split(":")[0], f"{v0:.2f}", f"{1e3 * s['t_stop']:.1f}", f"{1e3 * s['final_depth']:.2f}",
            rest, f"{s.get('impulse_ratio', math.nan):.3g}", *kd, f"{1e3 * ue:.2f}", f"{ovl:.3f}", f"{wall:.0f}"]


RUN_HEAD = ["run", "status", "v0 (m/s)", "t_stop (ms)", "final depth (mm)", "at rest", "gas/contact impulse",
            "KD d1 (mm)", "KD k (N/m)", "KD depth (mm)", "Uehara (mm)", "max overlap (d)", "wall s"]


def runs_table(folders) -> str:
    rows = []
    for a in folders:
        try:
            rows.append(run_row(Path(a)))
        except Exception as exc:  # noqa: BLE001 - reported in the table
            rows.append([Path(a).name, f"unreadable: {exc}"] + [""] * (len(RUN_HEAD) - 2))
    return harness.markdown_table(RUN_HEAD, rows)


def sweep_tables(rows, nog, stf, stiff) -> str:
    """Speeds with and without gas, and the stiffness points, as markdown."""
    from dpib_taichi.analysis.kd_fit import uehara_depth
    speeds = []
    for r, n in zip(rows, nog):
        v0 = abs(num(r, "v0"))
        d, dn = num(r, "final_depth"), num(n, "final_depth")
        ue = uehara_depth(v0, 0.012, 2500.0, PHI * 2500.0, MU_REPOSE)
        speeds.append([f"{v0:.2f}", f"{1e3 * d:.2f}", f"{1e3 * dn:.2f}", f"{d / dn if dn else math.nan:.3f}",
                       f"{1e3 * num(r, 't_stop'):.1f}", f"{num(r, 'impulse_ratio'):.3g}",
                       "yes" if math.isfinite(num(r, "t_rest")) else "no", f"{1e3 * ue:.2f}",
                       f"{num(r, 'wall_seconds'):.0f}"])
    d100 = num(stf[0], "final_depth") if stf else math.nan
    ks = [[f"{k:g}", f"{1e3 * num(r, 'final_depth'):.2f}", f"{num(r, 'final_depth') / d100 - 1:+.1%}",
           f"{1e3 * num(r, 't_stop'):.1f}", f"{num(r, 'max_overlap'):.3f}", f"{num(r, 'wall_seconds'):.0f}"]
          for k, r in zip(stiff, stf)]
    return (harness.markdown_table(["v0 (m/s)", "final depth (mm)", "no gas (mm)", "gas/no-gas", "t_stop (ms)",
                                    "gas/contact impulse", "at rest", "Uehara (mm)", "wall s"], speeds)
            + "\n" + harness.markdown_table(["k_n (N/m)", "final depth (mm)", "vs k_n = 100", "t_stop (ms)",
                                             "max overlap (d)", "wall s"], ks))


# m/s: the scene's 1 m/s in steps of 1e-4. That changes the depth by about a micrometre and t_stop by
# microseconds (d ~ v0^(2/3)), far below the scatter, but it decorrelates the runs at the impact: a
# change of 1e-7 m/s grows only 100-fold per 5 ms in the intruder's speed and leaves the runs
# correlated until about 25 ms of the 43 ms to the stop (measured on this scene).
SCATTER_V0 = (0.9998, 0.9999, 1.0, 1.0001, 1.0002)
PRECISION_KEYS = (("final_depth", "final depth", "mm", 1e3), ("t_stop", "t_stop", "ms", 1e3),
                  ("impulse_ratio", "gas/contact impulse", "-", 1.0))


def precision_report(rows) -> str:
    """f64 against mixed over perturbed starts (--precision): each run, then per quantity the mean
    and sample standard deviation of each precision, their difference and twice its standard
    error sqrt(s64^2/n64 + smx^2/nmx). Mixed is within the run-to-run scatter where the
    difference is at most twice its standard error (about a 95% two-sample test; with five
    runs a side it resolves differences of about the scatter itself). Returns markdown."""
    import statistics as st
    runs, by = [], {}
    for r in sorted(rows, key=lambda r: (r.get("time.precision", ""), num(r, "intruder.velocity"))):
        prec = str(r.get("time.precision", "")).strip('"')
        runs.append([prec, r.get("intruder.velocity", ""), r.get("status", ""),
                     *[f"{scale * num(r, k):.4g}" for k, _, _, scale in PRECISION_KEYS]])
        if r.get("status") == "finished":
            by.setdefault(prec, []).append(r)
    summary = []
    for k, what, unit, scale in PRECISION_KEYS:
        vals = {p: [scale * num(r, k) for r in by.get(p, [])] for p in ("f64", "mixed")}
        if min(len(v) for v in vals.values()) < 2:
            summary.append([f"{what} ({unit})", "-", "-", "-", "-", "fewer than 2 finished runs a side"])
            continue
        m = {p: st.mean(v) for p, v in vals.items()}
        sd = {p: st.stdev(v) for p, v in vals.items()}
        diff = m["mixed"] - m["f64"]
        bound = 2.0 * math.sqrt(sum(sd[p] ** 2 / len(vals[p]) for p in vals))
        summary.append([f"{what} ({unit})", f"{m['f64']:.4g} +- {sd['f64']:.2g}", f"{m['mixed']:.4g} +- {sd['mixed']:.2g}",
                        f"{diff:+.3g}", f"{bound:.3g}", "yes" if abs(diff) <= bound else "NO"])
    return (harness.markdown_table(["precision", "intruder.velocity (m/s)", "status", "final depth (mm)",
                                    "t_stop (ms)", "gas/contact impulse"], runs)
            + "\n" + harness.markdown_table(["quantity", "f64: mean +- std", "mixed: mean +- std",
                                             "mixed - f64", "2 x standard error", "within the scatter"],
                                            summary))


def main(argv=None) -> int:
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "runs" / "crater_study"), help="folder of the sweeps")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--deep", action="store_true")
    ap.add_argument("--precision", action="store_true", help="f64 against mixed over perturbed starts")
    ap.add_argument("--report", nargs="+", metavar="SWEEP_DIR",
                    help="only the trend report, from the summary.csv of these sweep folders (finished points)")
    ap.add_argument("--table", nargs="+", metavar="RUN_DIR", help="only the table of these run folders")
    ap.add_argument("--results", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--measured", default=None,
                    help="with --table or --report: the machine that ran the runs, for the page (a run "
                         "file records its arch, threads and Taichi, not the machine)")
    args = ap.parse_args(argv)
    info = harness.machine()
    cmd = harness.command("crater_study", argv)

    def section(title, body):
        where = harness.machine_line(info=info)
        if args.table or args.report:
            where = "runs measured on " + (args.measured or "a machine the run files do not record")
        path = harness.write_section("crater", title, body, cmd, where, PAGE_TITLE, PAGE_INTRO, out=args.results)
        print(body)
        print("wrote", path)

    if args.table:
        section("Runs", "Each run folder from `python -m dpib_taichi run scenes/crater.toml --out RUN_DIR` "
                "(or a `--set` variant); wall s: the run file's stepping seconds.\n\n" + runs_table(args.table))
        return 0
    if args.report:
        rows = []
        for d in args.report:
            if not (Path(d) / "summary.csv").is_file():
                print(f"error: --report {d}: no summary.csv there (a sweep writes it when it ends)", file=sys.stderr)
                return 2
            with open(Path(d) / "summary.csv") as fh:
                rows += [r for r in csv.DictReader(fh) if r.get("status") == "finished"]
        section("Speed sweep trends", trend_report(rows))
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    speeds = [0.5, 1.0, 1.5, 2.0]
    vlist = "[" + ",".join(f"{v:g}" for v in speeds) + "]"
    if args.deep:
        rows = sweep(DEEP, out / "deep", [f"intruder.velocity={vlist}"], [], args.jobs)
        section("Four impact speeds on a 3 D bed (scenes/study/crater_deep.toml)", trend_report(rows))
        return 0
    if args.precision:
        vl = "[" + ",".join(f"{v!r}" for v in SCATTER_V0) + "]"
        rows = sweep(SCENE, out / "precision", ['time.precision=["f64","mixed"]', f"intruder.velocity={vl}"],
                     ["time.end=0.06", "render.interval=0.01", "output.plots=false"], args.jobs)
        section("f64 against mixed over perturbed starts", (
            "scenes/crater.toml in f64 and in mixed precision, each from the impact speeds "
            + ", ".join(f"{v!r}" for v in SCATTER_V0) + " m/s (steps of 1e-4, which the contacts amplify "
            "into different runs on the same bed; physically about 1 um in depth), to t = 0.06 s (the sphere stops at about 44 ms). Within the scatter: the "
            "difference of the means at most twice its standard error. For scale, the Runs section has "
            "the scatter over three beds. (The runs' wall times are not shown: two ran at a time, "
            "beside other work.)\n\n" + precision_report(rows)))
        return 0
    stiff = [100.0, 400.0] if args.quick else [100.0, 200.0, 400.0, 800.0]
    rows = sweep(SCENE, out / "speeds", [f"intruder.velocity={vlist}"], ["render.interval=0.01"], args.jobs)
    with tempfile.TemporaryDirectory() as td:
        ng = nogas_scene(Path(td))
        nog = sweep(ng, out / "nogas", [f"intruder.velocity={vlist}"], ["render.interval=0.01"], args.jobs)
    klist = "[" + ",".join(f"{k:g}" for k in stiff) + "]"
    stf = sweep(SCENE, out / "stiffness", [f"contact.k_n={klist}"],
                ["intruder.velocity=2.0", "render.interval=0.01"], args.jobs)
    section("Impact speeds, gas against no gas, stiffness", sweep_tables(rows, nog, stf, stiff))
    return 0


if __name__ == "__main__":
    sys.exit(main())
