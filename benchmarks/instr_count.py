"""Instructions, branch mispredictions and cache misses per DEM step, ours against LAMMPS: counts
that barely move with the machine's load (within ~2% between runs).

    python benchmarks/instr_count.py [--steps 10 40] [--l2 524288] [--beads 32768]

The timed ratio of dem_throughput.py moves by tens of per cent between minutes on a shared
machine; this counts instead. Each code runs on one core (ours with one thread, LAMMPS one rank)
on dem_throughput.py's bed (its cache must exist: run dem_throughput.py once) for two step counts
under valgrind's cachegrind (``--branch-sim=yes --cache-sim=yes --LL=<l2>,8,64``); the
difference of the two runs' totals over the difference of their steps is one step's cost
(start-up, compilation and input cancel, up to a run-to-run spread of the order of 1e8
instructions in ours, from Python and the Taichi runtime: a 2- and a 6-step run gave 130 M and
40 M per step in two tries, the default 10 and 40 steps 37.2-38.2 M in five; ours also prints a
note when its two runs rebuilt the lists a different number of times). Ours steps as dpib run
does (Model.advance, after dem_throughput's start-up: load, prime, a step, a reorder, a step);
LAMMPS runs benchmarks/lammps/in.bed. Both runs of a pair run at once, one per core.

What the counts are: cachegrind simulates a first-level data cache like the host's and, here, a
last level of the size of one core's L2 (--l2 bytes, 8-way, 64-byte lines), so "L2 misses" are the
lines that come from beyond a core's L2; its branch predictor is a simple model (a table of
2-bit counters for conditional branches, a branch-target buffer for indirect ones), not the
hardware's, so its mispredictions are indicative only. The counts cover the whole process: for
ours they include the Python and Taichi runtime work of each step (launches, the rebuild flag
read), as LAMMPS's include its neighbour checks and fixes.

Needs valgrind (Debian: apt-get install valgrind) and, for LAMMPS, lmp on PATH. Output: a
markdown table on stdout.
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import dem_throughput as dtp  # noqa: E402

EVENTS = [("I refs", "instructions"), ("Branches", "branches"), ("Mispredicts", "mispredicts"),
          ("D   refs", "data refs"), ("D1  misses", "D1 misses"), ("LLd misses", "L2 misses")]


def child(bed, steps):
    """Ours, one thread: dem_throughput's start-up, then `steps` fused steps."""
    from dpib_taichi import backend
    backend.init("cpu", "f64", 1)
    st = dict(np.load(bed))
    m, _ = dtp.build_model(st["diameter"].shape[0], tuple(float(v) for v in st["box"]))
    dtp.start_up(m, st)
    m.advance(steps)
    dtp.check_flags(m, "instr_count")
    print(f"list builds {m.dem.builds}", flush=True)


def totals(text):
    """cachegrind's summary lines -> {event: count} (the total of each line, before its split)."""
    out = {}
    for key, name in EVENTS:
        mt = re.search(r"==\d+== " + re.escape(key).replace("\\ ", r"\s+") + r":\s+([\d,]+)", text)
        if mt is None:
            raise SystemExit(f"cachegrind printed no '{key}' line:\n{text[-2000:]}")
        out[name] = int(mt.group(1).replace(",", ""))
    return out


def grind(cmd, l2):
    return ["valgrind", "--tool=cachegrind", "--branch-sim=yes", "--cache-sim=yes", f"--LL={l2},8,64",
            "--cachegrind-out-file=/dev/null"] + cmd


def per_step(label, cmds, steps, env=None):
    """Run the two commands (steps[0], steps[1]) at once; the per-step difference of their totals."""
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env) for c in cmds]
    outs = [p.communicate()[0] for p in procs]
    for p, o in zip(procs, outs):
        if p.returncode != 0:
            raise SystemExit(f"{label}: rc {p.returncode}:\n{o[-3000:]}")
    t0, t1 = totals(outs[0]), totals(outs[1])
    builds = [re.search(r"list builds (\d+)", o) for o in outs]
    if all(builds) and builds[0].group(1) != builds[1].group(1):
        print(f"note: {label}: the two runs rebuilt the lists {builds[0].group(1)} and {builds[1].group(1)} "
              f"times: the difference carries whole builds (choose other --steps)", flush=True)
    return {k: (t1[k] - t0[k]) / (steps[1] - steps[0]) for k in t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs=2, default=[10, 40], help="the two step counts")
    ap.add_argument("--l2", type=int, default=524288, help="simulated last-level cache, bytes (one core's L2)")
    ap.add_argument("--beads", type=int, default=32768)
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--bed", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.bed is None:
        a.bed = dtp.bed_path(a.beads)
    if a.child is not None:
        return child(a.bed, a.child)
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind not found (Debian: apt-get install valgrind)")
    if not os.path.exists(a.bed):
        raise SystemExit(f"no bed at {a.bed}: run python benchmarks/dem_throughput.py --beads {a.beads} once")
    lo, hi = a.steps
    if not 0 <= lo < hi:
        raise SystemExit(f"--steps {lo} {hi}: need 0 <= first < second")
    st = dict(np.load(a.bed))
    n = int(st["diameter"].shape[0])
    print(f"bed {a.bed}: {n} beads; steps {lo} and {hi}; simulated L2 {a.l2} B", flush=True)
    me = os.path.abspath(__file__)
    rows = {"dpib_taichi (1 thread)": per_step(
        "ours", [grind([sys.executable, me, "--bed", a.bed, "--child", str(k)], a.l2) for k in (lo, hi)], (lo, hi))}
    lmp = shutil.which("lmp")
    if lmp and not a.no_lammps:
        scene = dtp.bench_scene(st["box"])
        work = tempfile.mkdtemp(prefix="instr_count_")
        try:
            cmds = [grind(dtp.lammps_command(lmp, st, scene, work, k, os.path.join(work, f"log_{k}")), a.l2) for k in (lo, hi)]
            rows["LAMMPS (1 rank)"] = per_step("LAMMPS", cmds, (lo, hi), env=dict(os.environ, OMP_NUM_THREADS="1"))
        finally:
            shutil.rmtree(work, ignore_errors=True)
    names = [name for _, name in EVENTS]
    lines = ["| code, per step | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for code, r in rows.items():
        lines.append(f"| {code} | " + " | ".join(f"{r[k] / 1e6:.3f} M ({r[k] / n:.1f}/bead)" for k in names) + " |")
    if len(rows) == 2:
        ours, lam = rows.values()
        lines.append("| ours / LAMMPS | " + " | ".join(f"{ours[k] / lam[k]:.2f}" for k in names) + " |")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
