"""The coupled crater step's cost against a baseline revision, in f64 and mixed precision.

    python -m benchmarks.crater_step --baseline REV [--end 0.01] [--rounds 2] [--threads N]
                                     [--out DIR]

What is timed: ``dpib run scenes/crater.toml`` (47,296 1 mm beads, 16^3 gas cells, the free
12 mm intruder at 1 m/s half a millimetre above the bed, so the impact is in the segment) from
t = 0 to ``--end``, with one snapshot at the end, no plots and the renderer's frames only at the
two ends. The figure is the run file's ``wall_seconds`` (the stepping: compilation, the bed's
loading and the frames excluded) per bead-step. Three runs per round, in this order:

    baseline f64      the package and the scenes of the git revision --baseline, exported with
                      ``git archive`` (harness.export_revision) and first on PYTHONPATH
    this f64          this checkout
    this mixed        this checkout with time.precision = "mixed"

Rounds alternate so that a change of the machine's load hits all three; each figure is the
median over the rounds. Ratios: the baseline's time over each run's (a speed-up above 1), as the
ratio of the medians and, paired within each round (a slow drift of the machine cancels in a
pair), the median and the range of the per-round ratios.
The CPU target: the coupled crater step in mixed precision at least 1.3x faster than in f64 at
40a4d3f, before the work on production scale began.

Writes the section "Crater step against a baseline" of benchmarks/results/coupled_step.md.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile

from benchmarks import harness

RUNS = (("baseline f64", "base", None), ("this f64", "this", None), ("this mixed", "this", "mixed"))


def run_once(root: str, end: float, precision: str | None, threads: int | None, work: str) -> dict:
    """One crater segment with the package under ``root``; its run file's stepping figures."""
    import h5py
    out = os.path.join(work, "run")
    cmd = [sys.executable, "-m", "dpib_taichi", "run", os.path.join(root, "scenes", "crater.toml"),
           "--out", out, "--force", "--quiet", "--set", f"time.end={end!r}",
           "--set", f"output.snapshot_interval={end!r}", "--set", "output.plots=false",
           "--set", f"render.interval={end!r}"]
    if precision:
        cmd += ["--set", f'time.precision="{precision}"']
    if threads:
        cmd += ["--threads", str(threads)]
    env = dict(os.environ, PYTHONPATH=root)
    p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"crater_step: the run in {root} failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
    with h5py.File(os.path.join(out, "run.h5"), "r") as f:
        steps, wall = int(f.attrs["steps"]), float(f.attrs["wall_seconds"])
        beads = int(f.attrs["derived.n_beads"])
    return dict(steps=steps, wall_s=wall, beads=beads, ns=1e9 * wall / (steps * beads))


def main(argv=None) -> int:
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="git revision to compare against (the target's: 40a4d3f)")
    ap.add_argument("--end", type=float, default=0.01, help="simulated seconds per run (0.01: 953 steps)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    base_rev = harness.revision(a.baseline)
    this_rev = harness.revision("HEAD")
    machine = harness.machine_line(threads=a.threads, precision="f64 and mixed")
    got = {label: [] for label, _, _ in RUNS}
    with tempfile.TemporaryDirectory() as base, tempfile.TemporaryDirectory() as work:
        harness.export_revision(base_rev, base, ("dpib_taichi", "scenes"))
        roots = {"base": base, "this": str(harness.ROOT)}
        for r in range(a.rounds):
            for label, who, prec in RUNS:
                got[label].append(run_once(roots[who], a.end, prec, a.threads, work))
                x = got[label][-1]
                print(f"round {r + 1} {label}: {x['steps']} steps, {x['wall_s']:.1f} s, {x['ns']:.1f} ns/bead-step",
                      flush=True)
    med = {label: statistics.median(x["ns"] for x in got[label]) for label in got}
    b = med["baseline f64"]
    rows = []
    for label in got:
        paired = [xb["ns"] / x["ns"] for xb, x in zip(got["baseline f64"], got[label])]
        rows.append([label, f"{min(x['ns'] for x in got[label]):.1f}", f"{med[label]:.1f}",
                     f"{max(x['ns'] for x in got[label]):.1f}", f"{b / med[label]:.3f}",
                     f"{statistics.median(paired):.3f}", f"{min(paired):.3f} - {max(paired):.3f}"])
    steps = got["baseline f64"][0]["steps"]
    body = (f"Baseline {base_rev}, this checkout {this_rev}. scenes/crater.toml from t = 0 to {a.end:g} s "
            f"({steps} DEM steps, the impact's first {a.end - 5e-4:.3g} s), the run file's stepping seconds per "
            f"bead-step; {a.rounds} alternating rounds (benchmarks/crater_step.py).\n\n"
            + harness.markdown_table(["run", "ns / bead-step, min", "median", "max",
                                      "speed-up (baseline / run, medians)", "paired speed-up, median",
                                      "paired, range"], rows))
    path = harness.write_section("coupled_step", "Crater step against a baseline", body,
                                 harness.command("crater_step", argv), machine, out=a.out)
    print(body)
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
