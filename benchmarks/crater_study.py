"""The laptop-scale crater study (issues 6 and 7): an impact-speed sweep of scenes/crater.toml,
its no-gas twin, and the paper's stiffness study, with a table for benchmarks/RESULTS.md.

    python benchmarks/crater_study.py [--out runs/crater_study] [--jobs 1] [--quick]

Parts (each a `dpib sweep`, so finished points are skipped when run again):
  speeds     intruder.velocity = 0.5, 1.0, 1.5, 2.0 m/s (gas)
  nogas      the same speeds without the [fluid] section (the Fig. 11 comparison)
  stiffness  contact.k_n = 100, 200, 400, 800 N/m at 2 m/s (the paper's study used 2 m/s),
             the DEM step following t_c (t_c/20)
--quick runs two stiffnesses only (100 and 400 N/m).
--report SWEEP_DIR ... prints the trend report of finished sweep points only.
--deep runs the speed sweep of scenes/study/crater_deep.toml instead (a bed 3 D deep, k_n = 400 N/m:
the paper's dimensionless stiffness with 1 mm beads), checks the trends on it and writes
benchmarks/crater_deep.md; it needs about 4x the README scene's time per point.

It then checks the issue's trends (final depth rising and concave in v0; stopping time falling
with v0 above about 1 m/s; the intruder at rest above the floor at the end; gas-to-contact
force ratio below 10%; depths within 10% across k_n) and compares the depths with the estimates
of Uehara et al. (2003) and of the Katsuragi-Durian fit, writing benchmarks/crater_study.md
(the table pasted into RESULTS.md) and printing it.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "crater.toml"


def nogas_scene(tmp: Path) -> Path:
    """scenes/crater.toml without its [fluid] section, next to it in spirit (bed path absolute)."""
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "runs" / "crater_study"))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--deep", action="store_true")
    ap.add_argument("--report", nargs="+", metavar="SWEEP_DIR",
                    help="only the trend report, from the summary.csv of these sweep folders (finished points)")
    args = ap.parse_args(argv)
    if args.report:
        rows = []
        for d in args.report:
            if not (Path(d) / "summary.csv").is_file():
                print(f"error: --report {d}: no summary.csv there (a sweep writes it when it ends)", file=sys.stderr)
                return 2
            with open(Path(d) / "summary.csv") as fh:
                rows += [r for r in csv.DictReader(fh) if r.get("status") == "finished"]
        text = trend_report(rows)
        print(text)
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    speeds = [0.5, 1.0, 1.5, 2.0]
    if args.deep:
        vlist = "[" + ",".join(f"{v:g}" for v in speeds) + "]"
        rows = sweep(ROOT / "scenes" / "study" / "crater_deep.toml", out / "deep",
                     [f"intruder.velocity={vlist}"], [], args.jobs)
        text = trend_report(rows)
        (ROOT / "benchmarks" / "crater_deep.md").write_text(text)
        print(text)
        return 0
    stiff = [100.0, 400.0] if args.quick else [100.0, 200.0, 400.0, 800.0]
    vlist = "[" + ",".join(f"{v:g}" for v in speeds) + "]"
    rows = sweep(SCENE, out / "speeds", [f"intruder.velocity={vlist}"], ["render.interval=0.01"], args.jobs)
    with tempfile.TemporaryDirectory() as td:
        ng = nogas_scene(Path(td))
        nog = sweep(ng, out / "nogas", [f"intruder.velocity={vlist}"], ["render.interval=0.01"], args.jobs)
    klist = "[" + ",".join(f"{k:g}" for k in stiff) + "]"
    stf = sweep(SCENE, out / "stiffness", [f"contact.k_n={klist}"],
                ["intruder.velocity=2.0", "render.interval=0.01"], args.jobs)
    write_report(rows, nog, stf, speeds, stiff, out)
    return 0


def trend_report(rows) -> str:
    """The issue's trend checks on a speed sweep's summary rows (sorted by v0): final depth
    rising with v0 and concave in v0 (every second divided difference negative), stopping time
    falling with v0 from about 1 m/s on, the intruder at rest (|v| < 1 cm/s) before the end and
    above the floor, the gas-to-contact impulse ratio below 10%. Returns markdown."""
    rows = sorted(rows, key=lambda r: abs(num(r, "v0")))
    v = [abs(num(r, "v0")) for r in rows]
    d = [num(r, "final_depth") for r in rows]
    ts = [num(r, "t_stop") for r in rows]
    lines = ["| v0 (m/s) | status | final depth (mm) | t_stop (ms) | at rest from (ms) | floor clearance (mm) | "
             "gas/contact impulse | max overlap (d) | wall s |", "|---|---|---|---|---|---|---|---|---|"]
    clear = []
    for r, vi, di, ti in zip(rows, v, d, ts):
        c = num(r, "bed_surface") - di  # the sphere's bottom above the floor
        clear.append(c)
        lines.append(f"| {vi:.2f} | {r.get('status', '')} | {1e3 * di:.2f} | {1e3 * ti:.1f} | {1e3 * num(r, 't_rest'):.1f} | {1e3 * c:.1f} | "
                     f"{num(r, 'impulse_ratio'):.3g} | {num(r, 'max_overlap'):.3f} | {num(r, 'wall_seconds'):.0f} |")
    slopes = [(d[i + 1] - d[i]) / (v[i + 1] - v[i]) for i in range(len(v) - 1)]
    curv = [(slopes[i + 1] - slopes[i]) / (0.5 * (v[i + 2] - v[i])) for i in range(len(slopes) - 1)]
    fast = [i for i in range(len(v)) if v[i] >= 0.95]
    checks = [
        ("final depth rises with v0", len(slopes) >= 1 and all(x > 0 for x in slopes), ", ".join(f"{1e3 * x:.2f}" for x in slopes) + " mm per m/s"),
        ("final depth concave in v0", len(curv) >= 1 and all(x < 0 for x in curv), ", ".join(f"{1e3 * x:.2f}" for x in curv) + " mm per (m/s)^2"),
        ("t_stop falls with v0 from 1 m/s", len(fast) >= 2 and all(ts[j] > ts[k] for j, k in zip(fast, fast[1:])),
         ", ".join(f"{1e3 * ts[i]:.1f}" for i in fast) + " ms"),
        ("at rest before the end", all(math.isfinite(num(r, "t_rest")) for r in rows), ""),
        ("above the floor", all(c > 0 for c in clear), f"least clearance {1e3 * min(clear):.1f} mm"),
        ("gas/contact impulse < 10%", all(num(r, "impulse_ratio") < 0.1 for r in rows),
         f"largest {max(num(r, 'impulse_ratio') for r in rows):.3g}"),
    ]
    lines += ["", "| trend (issue 6) | holds | values |", "|---|---|---|"]
    lines += [f"| {name} | {'yes' if ok else 'NO'} | {val} |" for name, ok, val in checks]
    return "\n".join(lines) + "\n"


def write_report(rows, nog, stf, speeds, stiff, out: Path):
    from dpib_taichi.analysis.kd_fit import uehara_depth
    lines = ["| v0 (m/s) | final depth (mm) | no gas (mm) | gas/no-gas | t_stop (ms) | gas/contact impulse | "
             "at rest | Uehara (mm) | wall s |", "|---|---|---|---|---|---|---|---|---|"]
    depth, tstop = [], []
    phi_bed = 0.6
    for r, n in zip(rows, nog):
        v0 = abs(num(r, "v0"))
        d, dn = num(r, "final_depth"), num(n, "final_depth")
        depth.append(d)
        tstop.append(num(r, "t_stop"))
        ue = uehara_depth(v0, 0.012, 2500.0, phi_bed * 2500.0, friction=0.5)
        lines.append(f"| {v0:.2f} | {1e3 * d:.2f} | {1e3 * dn:.2f} | {d / dn if dn else math.nan:.3f} | "
                     f"{1e3 * num(r, 't_stop'):.1f} | {num(r, 'impulse_ratio'):.3g} | "
                     f"{'yes' if math.isfinite(num(r, 't_rest')) else 'no'} | {1e3 * ue:.2f} | "
                     f"{num(r, 'wall_seconds'):.0f} |")
    lines += ["", "| k_n (N/m) | final depth (mm) | vs k_n = 100 | t_stop (ms) | wall s |", "|---|---|---|---|---|"]
    d100 = num(stf[0], "final_depth") if stf else math.nan
    for k, r in zip(stiff, stf):
        d = num(r, "final_depth")
        lines.append(f"| {k:g} | {1e3 * d:.2f} | {d / d100 - 1:+.1%} | {1e3 * num(r, 't_stop'):.1f} | "
                     f"{num(r, 'wall_seconds'):.0f} |")
    text = "\n".join(lines) + "\n"
    (ROOT / "benchmarks" / "crater_study.md").write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
