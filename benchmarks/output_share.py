"""The output's share of the crater run's wall time.

    python -m benchmarks.output_share [--precision f64 mixed] [--end 0.1] [--threads N] [--out DIR]

What is timed: the README's main job, ``dpib run scenes/crater.toml`` (47,296 1 mm beads, 16^3
gas cells, the 12 mm intruder at 1 m/s, t = 0 to 0.1 s: the whole impact), with its output as
the scene asks (a series row every 0.5 ms, a snapshot and a checkpoint every 10 ms), plots off
(they are drawn after the run). The figures are the run file's ``output_seconds`` (the flushes:
snapshots, run.h5, the checkpoint) and ``wall_seconds`` (the stepping after the first step; the
renderer's frames excluded, as hook_seconds), one run per precision. The target of the
production-scale work: output under 3% of the crater run's wall time.

Writes the section "Output share of the crater run" of benchmarks/results/output.md.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

from benchmarks import harness

SCENE = harness.ROOT / "scenes" / "crater.toml"


def run_once(end: float, precision: str, threads: int | None, work: str) -> dict:
    """One crater run of this checkout; its run file's output and stepping figures."""
    import h5py
    out = os.path.join(work, f"run_{precision}")
    cmd = [sys.executable, "-m", "dpib_taichi", "run", str(SCENE), "--out", out, "--force", "--quiet",
           "--set", f"time.end={end!r}", "--set", "output.plots=false",
           "--set", f'time.precision="{precision}"']
    if threads:
        cmd += ["--threads", str(threads)]
    p = subprocess.run(cmd, cwd=harness.ROOT, capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"output_share: the {precision} run failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
    with h5py.File(os.path.join(out, "run.h5"), "r") as f:
        a = {k: f.attrs[k] for k in ("steps", "wall_seconds", "output_seconds")}
    snaps = len(os.listdir(os.path.join(out, "snapshots")))
    ck = os.path.getsize(os.path.join(out, "checkpoint.h5"))
    return dict(steps=int(a["steps"]), wall=float(a["wall_seconds"]), output=float(a["output_seconds"]),
                snapshots=snaps, checkpoint_mib=ck / 2**20)


def main(argv=None) -> int:
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--precision", nargs="+", default=["f64", "mixed"], choices=["f64", "mixed", "f32"])
    ap.add_argument("--end", type=float, default=0.1, help="simulated seconds (the scene's own end: 0.1)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for prec in a.precision:
            x = run_once(a.end, prec, a.threads, work)
            share = x["output"] / x["wall"]
            print(f"{prec}: {x['steps']} steps, stepping {x['wall']:.1f} s, output {x['output']:.2f} s "
                  f"({100 * share:.2f}%)", flush=True)
            rows.append([prec, str(x["steps"]), f"{x['wall']:.1f}", f"{x['output']:.2f}", f"{100 * share:.2f}%",
                         str(x["snapshots"]), f"{x['checkpoint_mib']:.1f}"])
    body = (f"This checkout {harness.revision('HEAD')}. scenes/crater.toml from t = 0 to {a.end:g} s as the "
            "scene writes it (series every 0.5 ms, a snapshot and a checkpoint every 10 ms), plots off; "
            "output: the run file's output_seconds (flushes), stepping: its wall_seconds (the first step "
            "and the renderer's frames excluded); one run a precision (benchmarks/output_share.py). "
            "Target: under 3%.\n\n"
            + harness.markdown_table(["precision", "steps", "stepping s", "output s", "output / stepping",
                                      "snapshot files", "checkpoint MiB"], rows))
    path = harness.write_section("output", "Output share of the crater run", body,
                                 harness.command("output_share", argv),
                                 harness.machine_line(threads=a.threads, precision=", ".join(a.precision)),
                                 out=a.out)
    print("written:", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
