"""Compile times and Taichi's kernel profile of a coupled impact step (beads + gas + intruder).

    python -m benchmarks.kernel_profile [--arch cpu] [--beads 20000] [--steps 100]
                                        [--precision f64] [--threads N] [--top 25] [--out DIR]

Scene (generated, nothing to prepare): ``--beads`` glass beads of 1 mm (+- 4%) filled from the
lattice into a 4.8 cm box, Table 1's contact, air on 16^3 cells, a 12 mm glass sphere at 1 m/s
half a millimetre above the bed: the crater scene's set-up, on a bed that has not settled
(its first steps: a loose lattice that starts to fall, so the contacts are fewer than in a
settled bed).

Three child processes, so that each starts cold:
- cold compile: a fresh, empty offline cache (TI_OFFLINE_CACHE_FILE_PATH): the seconds from
  Taichi's start to the end of the first coupled step (building, compiling and the step);
- warm compile: the same again with the cache the first child filled;
- profile: Taichi's kernel profiler on (TI_KERNEL_PROFILER=1), ``--steps`` coupled steps after
  one warm-up flow step; its table (kernels by total time) and the wall time per step.

The page (DIR/kernel_profile.md) gets a section per arch and precision. On a GPU the profile
is the device time of each kernel; on the CPU the wall time of each launch.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time

from benchmarks import harness

PAGE_INTRO = ("Compile times (cold: an empty offline cache; warm: the cache filled) and Taichi's "
              "kernel profile of a coupled impact step (`python -m benchmarks.kernel_profile`).")


def scene(beads: int) -> dict:
    return {"name": "kernel_profile", "domain": {"size": [0.048, 0.048, 0.048], "on_escape": "remove"},
            "particles": {"diameter": 1e-3, "diameter_std": 4e-5, "density": 2500.0, "count": beads,
                          "seed": 11},
            "contact": {"k_n": 100.0, "e_n": 0.97, "e_t": 0.33, "friction": 0.1, "max_overlap": 0.3},
            "fluid": {"density": 1.2, "viscosity": 1.8e-5, "cells": [16, 16, 16]},
            "intruder": {"diameter": 0.012, "density": 2500.0, "above_bed": 5e-4, "velocity": 1.0},
            "time": {"end": 1.0}}


def child(a):
    """One child process: build, compile and step; print one JSON line."""
    t0 = time.perf_counter()
    arch = harness.init(a.arch, a.precision, threads=a.threads)
    from dpib_taichi.model import build
    from dpib_taichi.scene import toml_text
    from dpib_taichi.scene.load import load_scene
    data = scene(a.beads)
    data["time"]["precision"] = a.precision
    sc = load_scene(text=toml_text.dumps(data), name="kernel_profile")
    t_load = time.perf_counter()
    m = build(sc)
    m.start()
    m.step()
    harness.sync()
    first = time.perf_counter()
    out = dict(arch=arch, load_s=t_load - t0, first_step_s=first - t0, n_sub=m.n_sub,
               beads=int(m.dem.n[None]), dt=sc.derived["dt"])
    if a.child == "profile":
        import taichi as ti
        while m.step_index % m.n_sub:  # to the start of a flow step
            m.step()
        for _ in range(m.n_sub):  # one warm-up flow step
            m.step()
        harness.sync()
        ti.profiler.clear_kernel_profiler_info()
        t1 = time.perf_counter()
        for _ in range(a.steps):
            m.step()
        harness.sync()
        out["ms_per_step"] = 1e3 * (time.perf_counter() - t1) / a.steps
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            ti.profiler.print_kernel_profiler_info("count")
        out["table"] = buf.getvalue()
        out["kernel_ms"] = 1e3 * ti.profiler.get_kernel_profiler_total_time() / a.steps
    print("RESULT " + json.dumps(out))


def run_child(a, which: str, env: dict) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.kernel_profile", "--child", which, "--arch", a.arch,
           "--beads", str(a.beads), "--steps", str(a.steps), "--precision", a.precision]
    if a.threads:
        cmd += ["--threads", str(a.threads)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=harness.ROOT)
    wall = time.perf_counter() - t0
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        sys.exit(f"kernel_profile: the {which} child failed (exit {p.returncode}):\n{p.stdout}\n{p.stderr}")
    out = json.loads(lines[-1][len("RESULT "):])
    out["process_s"] = wall
    return out


def top_rows(table: str, top: int) -> str:
    """The first ``top`` kernel lines of the profiler's table (it lists them by total time)."""
    lines = table.rstrip("\n").splitlines()
    head = [i for i, ln in enumerate(lines) if ln.strip().startswith("[")]
    if not head:
        return table
    first = head[0]
    return "\n".join(lines[:first] + lines[first:first + top] + (["..."] if len(head) > top else []))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--beads", type=int, default=20000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--precision", default="f64", choices=("f64", "f32", "mixed"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--out", default=None)
    ap.add_argument("--child", choices=("build", "profile"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child(a)
    info = harness.machine()  # the load average at the start
    with tempfile.TemporaryDirectory(prefix="dpib_cache_") as cache:
        env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache, TI_SKIP_VERSION_CHECK="ON")
        cold = run_child(a, "build", env)
        warm = run_child(a, "build", env)
        prof = run_child(a, "profile", dict(env, TI_KERNEL_PROFILER="1"))
    arch = prof["arch"]
    rows = [["cold compile (empty cache): Taichi start to the end of the first step", harness.fmt(cold["first_step_s"], ".1f")],
            ["warm compile (cache filled): the same", harness.fmt(warm["first_step_s"], ".1f")],
            ["of which loading the scene (placing the beads)", harness.fmt(warm["load_s"], ".2f")],
            ["process, cold / warm (interpreter and imports included)",
             f"{cold['process_s']:.1f} / {warm['process_s']:.1f}"]]
    body = (f"{prof['beads']} beads, 16^3 gas cells, a 12 mm intruder; dt = {prof['dt']:.4g} s, "
            f"{prof['n_sub']} DEM steps a flow step.\n\n"
            + harness.markdown_table(["compile", "s"], rows)
            + f"\nProfile of {a.steps} coupled steps after a warm-up flow step: {prof['ms_per_step']:.2f} ms "
            f"a step by the wall clock, of which {prof['kernel_ms']:.2f} ms in kernels by the profiler "
            "(the rest: Python, launches, host reads). The kernels by total time "
            f"(the first {a.top}):\n\n"
            + "\n".join("    " + ln for ln in top_rows(prof["table"], a.top).splitlines()) + "\n")
    machine = harness.machine_line(arch, a.threads, a.precision, info=info)
    cmd = harness.command("kernel_profile", harness.argv_of(argv))
    path = harness.write_section("kernel_profile", f"{arch}, {a.precision}, {prof['beads']} beads", body, cmd,
                                 machine, page_title="Kernel profile and compile times", intro=PAGE_INTRO,
                                 out=a.out)
    print(path.read_text())


if __name__ == "__main__":
    main()
