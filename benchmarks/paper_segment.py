"""The paper's impact at full size on the CPU, for a short segment: 2.16 million beads.

    python -m benchmarks.paper_segment [--steps 300] [--arch cpu] [--threads N] [--count 2160000]
                                       [--source BED_SCENE] [--out DIR] [--results DIR] [--skip-small]

1. **The bed** (no 0.7 s preparation here: that is GPU work). A prepared bed of 0.5 mm beads
   (sigma 0.02 mm, the paper's; default the gas-size study's, scenes/study/gas_size/
   bed_05mm.toml: 94,593 beads in 24 x 24 mm, 17.4 mm deep, solid fraction 0.628, taken from
   the bed cache and prepared first if absent) is cut to its interior (the layer along its
   walls and the rough top dropped) and tiled into the paper's 6 x 6 cm floor, in layers, with
   a gap of one diameter between the copies so that no two beads overlap; the lowest 2,160,000
   beads (``--count``) are kept (6.9 cm deep: the seams lower the mean solid fraction). The seams are planes of looser packing: a bed for
   measuring the cost, not for physics. Written as ``DIR/bed_COUNT.h5`` (the layout of ``dpib
   prepare``'s bed).
2. **The segment**: ``dpib run`` (runner.run_scene) of a scene that extends
   scenes/paper/impact.toml with ``particles.from`` the tiled bed: gas (30 x 30 x 60 cells),
   the 1 cm intruder at 1.16 m/s half a millimetre above the bed, output; ``--steps`` DEM steps
   (several flow steps), a snapshot and a checkpoint at two thirds of them and at the end.
3. **The same at 47,296 beads**, twice, for ``--steps`` steps each: the paper's scene on a
   tiled bed of 47,296 beads in a 24 mm cube (12^3 gas cells of the paper's 2 mm, so the beads
   per gas cell, the contact law, the packing and the intruder are the paper scene's: the
   like-for-like reference of the cost per bead-step), and scenes/crater.toml (its cached bed:
   1 mm beads, 16^3 cells, the project's laptop case).

Each case runs twice, each time in a child process with its bed prepared before it: without
Taichi's kernel profiler (the stepping wall time and the peak memory: the profiler adds a cost to
every launch, 8 ms a step at 47k beads), then with it (TI_KERNEL_PROFILER=1, the phases).
Reported: the peak resident memory of the process (getrusage) against
``dpib check``'s estimate, the fields and the host's part at a flush (output/space.py
host_bytes); the wall time by phase: the kernels grouped by the module that defines them (DEM forces
and integration, neighbour lists and binning, reorder, guards and sums, gas-bead exchange, gas
predictor and correction, pressure solve, immersed boundary, transfers to the host), the output
(the run file's ``output_seconds``) and the host's share (the profiled stepping wall time less
the kernels and the output: Python, launches, reads, the profiler); and the cost per bead-step,
of the whole step and of the kernels alone. The table goes to
DIR/paper_segment.md (default benchmarks/results).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks import harness

ROOT = harness.ROOT
SOURCE = ROOT / "scenes" / "study" / "gas_size" / "bed_05mm.toml"
BOX = (0.06, 0.06, 0.12)
COUNT = 2_160_000
SMALL, SMALL_BOX, SMALL_CELLS = 47_296, (0.024, 0.024, 0.024), (12, 12, 12)  # the like-for-like 47k
PHASES = {  # module (under dpib_taichi/) -> phase
    "physics/dem/forces.py": "DEM forces", "physics/dem/laws.py": "DEM forces",
    "physics/dem/integration.py": "DEM integration", "physics/dem/lists.py": "lists and binning",
    "physics/dem/cells.py": "lists and binning", "physics/dem/state.py": "reorder and state",
    "physics/dem/guards.py": "guards and sums", "physics/intruder.py": "intruder",
    "coupling/exchange.py": "gas-bead exchange", "coupling/ib.py": "immersed boundary",
    "physics/fluid/flow.py": "gas predictor and correction",
    "physics/fluid/pressure/": "pressure solve",
}
ORDER = ("DEM forces", "DEM integration", "lists and binning", "reorder and state", "guards and sums",
         "intruder", "gas-bead exchange", "gas predictor and correction", "pressure solve",
         "immersed boundary", "transfers to the host", "other kernels")


# ----------------------------------------------------------------------------- the bed
def tile_bed(source_bed: str, out: str, count: int = COUNT, box=BOX) -> dict:
    """The tiled bed of the module docstring, written to ``out``; returns its report."""
    import h5py

    from dpib_taichi.analysis.bed import bed_report
    from dpib_taichi.scene import toml_text
    with h5py.File(source_bed, "r") as f:
        g = f["snapshots/000000/particles"]
        x, r = np.asarray(g["position"]), np.asarray(g["radius"])
        src_box = [float(v) for v in toml_text.loads(str(f.attrs["scene"]))["domain"]["size"]]
        height = float(f.attrs["bed_height"])
    d = 2.0 * float(r.mean())
    a, top = 1.5 * d, height - 1.5 * d  # the wall layer and the rough top cut off
    keep = (x[:, 0] > a) & (x[:, 0] < src_box[0] - a) & (x[:, 1] > a) & (x[:, 1] < src_box[1] - a) & (x[:, 2] < top)
    x, r = x[keep], r[keep]
    x[:, :2] -= a
    period = np.array([src_box[0] - 2 * a + d, src_box[1] - 2 * a + d, top + d])
    nx, ny = (int(math.ceil(box[i] / period[i])) for i in range(2))
    nz = int(math.ceil(count / (len(x) * nx * ny * 0.8))) + 1
    xs, rs = [], []
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                xs.append(x + period * np.array([i, j, k]))
                rs.append(r)
    X, R = np.concatenate(xs), np.concatenate(rs)
    inside = np.all((X - R[:, None] > 1e-9) & (X + R[:, None] < np.array(box) - 1e-9), axis=1)
    X, R = X[inside], R[inside]
    order = np.argsort(X[:, 2], kind="stable")[:count]
    X, R = X[order], R[order]
    if len(X) < count:
        raise SystemExit(f"paper_segment: the tiles hold {len(X)} beads, fewer than {count}")
    rep = bed_report(X, R, list(box))
    with h5py.File(out, "w") as f:
        s = f.create_group("snapshots/000000")
        s.attrs["time"] = 0.0
        p = s.create_group("particles")
        p.create_dataset("position", data=X)
        p.create_dataset("velocity", data=np.zeros_like(X))
        p.create_dataset("angular_velocity", data=np.zeros_like(X))
        p.create_dataset("radius", data=R)
        f.attrs["scene"] = (ROOT / "scenes" / "paper" / "impact_bed.toml").read_text()
        f.attrs["source_run"] = f"tiled from {source_bed} by benchmarks/paper_segment.py"
        for k in ("beads", "bed_height", "flatness", "solid_fraction"):
            f.attrs[k] = rep[k]
    return rep


# ----------------------------------------------------------------------------- a run
def kernel_phases() -> dict:
    """{kernel function name: phase} from the package's sources (the @ti.kernel definitions)."""
    out = {}
    pkg = ROOT / "dpib_taichi"
    for path in pkg.rglob("*.py"):
        rel = str(path.relative_to(pkg))
        phase = next((v for k, v in PHASES.items() if rel == k or (k.endswith("/") and rel.startswith(k))), None)
        if phase is None:
            continue
        for m in re.finditer(r"@ti\.kernel\s*\n\s*def\s+(\w+)", path.read_text()):
            out.setdefault(m.group(1), phase)
    return out


def child(scene: str, out: str, overrides: list, threads: int | None, arch: str = "cpu"):
    """One segment in this process (the kernel profiler is on by the environment); prints RESULT."""
    import contextlib
    import io

    import h5py

    import taichi as ti

    from dpib_taichi import model as model_mod
    from dpib_taichi.runner import run_scene
    advance, cleared = model_mod.Model.advance, []

    def after_first_step(self, k):  # the profile of the stepping that wall_seconds times
        if not cleared:
            ti.profiler.clear_kernel_profiler_info()
            cleared.append(True)
        return advance(self, k)
    model_mod.Model.advance = after_first_step
    t0 = time.perf_counter()
    path = run_scene(scene, out, overrides=overrides, arch=arch, threads=threads, force=True, quiet=True)
    total = time.perf_counter() - t0
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        ti.profiler.print_kernel_profiler_info("count")
    with h5py.File(path, "r") as f:
        attrs = {k: f.attrs[k] for k in ("steps", "wall_seconds", "compile_seconds", "output_seconds",
                                         "derived.memory_bytes", "derived.n_beads", "derived.n_sub")}
    res = {k: float(v) for k, v in attrs.items()}
    res.update(table=buf.getvalue(), process_s=total,
               peak_rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    print("RESULT " + json.dumps(res), flush=True)


def profile_rows(table: str) -> list:
    """(kernel name, total s) of each line of the profiler's table."""
    rows = []
    for ln in table.splitlines():
        m = re.match(r"\[\s*[\d.]+%\s+([\d.]+)\s+s\s+\d+x\s*\|.*\]\s+(\S+)", ln.strip())
        if m:
            rows.append((m.group(2), float(m.group(1))))
    return rows


def phases(table: str) -> dict:
    by_name = kernel_phases()
    out = {}
    for name, secs in profile_rows(table):
        base = re.sub(r"_c\d+_\d+_kernel_\d+_\w+$", "", name)
        if base.startswith(("ndarray_to_ext_arr", "tensor_to_ext_arr", "ext_arr_to", "snode_")):
            phase = "transfers to the host"
        else:
            phase = by_name.get(base, "other kernels")
        out[phase] = out.get(phase, 0.0) + secs
    return out


def run_child(scene: str, out: str, overrides: list, threads: int | None, arch: str = "cpu",
              profile: bool = True) -> dict:
    """The segment in a child process (its bed prepared here first, so that the profile and the
    peak memory are the segment's alone), with the kernel profiler on or off; its RESULT with the
    host estimate of output/space.py."""
    from dpib_taichi.output.space import host_bytes
    from dpib_taichi.runner import ensure_scene_bed
    from dpib_taichi.scene.load import load_scene
    sc = load_scene(scene, overrides, place=False)
    ensure_scene_bed(scene, sc, arch, threads, print)
    code = ("import sys; from benchmarks.paper_segment import child; "
            f"child({scene!r}, {out!r}, {overrides!r}, {threads!r}, {arch!r})")
    env = dict(os.environ, TI_KERNEL_PROFILER="1" if profile else "0")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        raise SystemExit(f"paper_segment: the run of {scene} failed (exit {p.returncode}):\n{p.stdout[-3000:]}\n"
                         f"{p.stderr[-3000:]}")
    res = json.loads(lines[-1][len("RESULT "):])
    res["host_bytes"] = float(host_bytes(sc))
    return res


# ----------------------------------------------------------------------------- main
def segment_scene(folder: Path, bed: Path, steps: int, box=BOX, cells=None, name="segment.toml") -> Path:
    """A scene extending scenes/paper/impact.toml on the tiled bed, ``steps`` DEM steps long, in
    ``box`` (with cells: that gas grid, else the paper's)."""
    from dpib_taichi.scene.load import load_scene
    dt = load_scene(str(ROOT / "scenes" / "paper" / "impact.toml"), place=False).derived["dt"]
    text = (f'# benchmarks/paper_segment.py: the paper\'s impact on a tiled bed, {steps} DEM steps\n'
            f'extends = {str(ROOT / "scenes" / "paper" / "impact.toml")!r}\n'
            'without = ["particles.prepare", "render"]\nname = "paper_segment"\n\n'
            f'[domain]\nsize = {list(box)}\n\n[particles]\nfrom = {str(bed)!r}\ndensity = 2500.0\n\n'
            + (f'[fluid]\ncells = {list(cells)}\n\n' if cells else '') +
            f'[time]\nend = {steps * dt!r}\n\n'
            f'[output]\nsnapshot_interval = {(2 * steps // 3) * dt!r}\nplots = false\n')
    path = folder / name
    path.write_text(text)
    return path


def main(argv=None) -> int:
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--arch", default="cpu", help="Taichi arch (cpu, cuda, ...)")
    ap.add_argument("--count", type=int, default=COUNT, help="beads of the tiled bed (default 2,160,000)")
    ap.add_argument("--source", default=str(SOURCE), help="the bed scene tiled (0.5 mm beads)")
    ap.add_argument("--out", default=str(harness.CACHE / "paper_segment"), help="working folder")
    ap.add_argument("--results", default=None, help="the results folder (default benchmarks/results)")
    ap.add_argument("--skip-small", action="store_true", help="no 47k runs")
    a = ap.parse_args(argv)
    info = harness.machine()
    work = Path(a.out).resolve()
    work.mkdir(parents=True, exist_ok=True)
    from dpib_taichi.runner import ensure_bed

    def tiled(count, box, tag=""):
        bed = work / f"bed_{count}{tag}.h5"
        if not bed.exists():
            src = ensure_bed(a.source, arch=a.arch, threads=a.threads)
            t0 = time.perf_counter()
            rep = tile_bed(src, str(bed), count=count, box=box)
            print(f"tiled bed: {rep['beads']} beads in {box}, surface at {rep['bed_height']:.4g} m, solid "
                  f"fraction {rep['solid_fraction']:.3f} ({time.perf_counter() - t0:.0f} s)")
        return bed
    scene = segment_scene(work, tiled(a.count, BOX), a.steps)
    runs = {}

    def twice(path, out, overrides):
        """The run without the profiler (its stepping wall time and peak memory: the profiler adds
        a cost per launch), then with it (the phases)."""
        plain = run_child(path, out, overrides, a.threads, a.arch, profile=False)
        r = run_child(path, out, overrides, a.threads, a.arch, profile=True)
        r.update(profiled_wall=r["wall_seconds"], wall_seconds=plain["wall_seconds"], peak_rss=plain["peak_rss"])
        return r
    if not a.skip_small:
        small = segment_scene(work, tiled(SMALL, SMALL_BOX, "_cube"), a.steps, SMALL_BOX, SMALL_CELLS,
                              "segment_small.toml")
        runs["paper scene (47k)"] = twice(str(small), str(work / "segment_small"), [])
        print("paper scene at 47k done", flush=True)
        from dpib_taichi.scene.load import load_scene
        dt = load_scene(str(ROOT / "scenes" / "crater.toml"), place=False).derived["dt"]
        crater = work / "crater.toml"  # scenes/crater.toml without its renderer (not a physics cost)
        crater.write_text(f'extends = {str(ROOT / "scenes" / "crater.toml")!r}\nwithout = ["render"]\n'
                          'name = "crater_segment"\n')
        runs["crater (47k)"] = twice(str(crater), str(work / "crater"),
                                         [f"time.end={a.steps * dt!r}", f"output.snapshot_interval={(2 * a.steps // 3) * dt!r}",
                                          "output.plots=false"])
        print("crater done", flush=True)
    runs[f"paper ({a.count / 1e6:.3g}M)"] = twice(str(scene), str(work / "segment"), [])
    header = ["phase"] + [f"{k}: s" for k in runs] + [f"{k}: ns / bead-step" for k in runs]
    per = {}
    for k, r in runs.items():
        ph = phases(r["table"])
        kern = sum(ph.values())
        ph["output (flushes)"] = r["output_seconds"]
        ph["host (Python, launches, reads, the profiler)"] = max(0.0, r["profiled_wall"] - kern - r["output_seconds"])
        per[k] = ph
    names = [p for p in ORDER if any(p in v for v in per.values())] + ["output (flushes)",
                                                                         "host (Python, launches, reads, the profiler)"]
    rows = []
    for p in names:
        row = [p] + [harness.fmt(per[k].get(p, 0.0), ".2f") for k in runs]
        row += [harness.fmt(1e9 * per[k].get(p, 0.0) / (r["derived.n_beads"] * r["steps"]), ".1f")
                for k, r in runs.items()]
        rows.append(row)
    rows.append(["stepping wall time, profiled"] + [harness.fmt(r["profiled_wall"], ".1f") for r in runs.values()]
                + [harness.fmt(1e9 * r["profiled_wall"] / (r["derived.n_beads"] * r["steps"]), ".1f") for r in runs.values()])
    rows.append(["stepping wall time, no profiler (first step excluded)"]
                + [harness.fmt(r["wall_seconds"], ".1f") for r in runs.values()]
                + [harness.fmt(1e9 * r["wall_seconds"] / (r["derived.n_beads"] * r["steps"]), ".1f") for r in runs.values()])
    mem = harness.markdown_table(
        ["run", "beads", "steps", "flow steps", "first step s (compile)", "peak RSS (GiB)",
         "dpib check: fields (GiB)", "dpib check: fields + host (GiB)", "RSS / (fields + host)"],
        [[k, f"{int(r['derived.n_beads']):,}", int(r["steps"]), int(r["steps"] // r["derived.n_sub"]),
          harness.fmt(r["compile_seconds"], ".1f"), harness.fmt(r["peak_rss"] / 2**30, ".2f"),
          harness.fmt(r["derived.memory_bytes"] / 2**30, ".2f"),
          harness.fmt((r["derived.memory_bytes"] + r["host_bytes"]) / 2**30, ".2f"),
          harness.fmt(r["peak_rss"] / (r["derived.memory_bytes"] + r["host_bytes"]), ".3f")]
         for k, r in runs.items()])
    body = ("The paper's impact (scenes/paper/impact.toml: gas on 30 x 30 x 60 cells, the 1 cm intruder at "
            "1.16 m/s, output) on a tiled bed of 2.16 million 0.5 mm beads, for a segment of "
            f"{a.steps} DEM steps with a snapshot and a checkpoint, against the same scene on 47,296 "
            "beads of the same tiles in a 24 mm cube (12^3 cells of the paper's 2 mm: the like-for-like "
            "reference) and scenes/crater.toml (47,296 1 mm beads, 16^3 cells) for as many steps. Phases: Taichi's kernel profiler over the "
            "stepping after the first step (which compiles), the kernels grouped by the module that "
            "defines them; output: the run file's output_seconds; host: the profiled run's stepping wall "
            "time less both (the profiler's own cost per launch included). Each case runs twice: without "
            "the profiler for the stepping wall time, the cost per bead-step and the peak memory, then "
            "with it for the phases. Memory: the process's peak resident memory against `dpib check`'s "
            "estimate.\n\n" + mem + "\n" + harness.markdown_table(header, rows))
    cost = {k: 1e9 * r["wall_seconds"] / (r["derived.n_beads"] * r["steps"]) for k, r in runs.items()}
    big = cost[f"paper ({a.count / 1e6:.3g}M)"]
    kern = {k: 1e9 * sum(v for p, v in per[k].items() if p in ORDER) / (r["derived.n_beads"] * r["steps"])
            for k, r in runs.items()}  # the kernels alone: the stepping less the output and the host
    kbig = kern[f"paper ({a.count / 1e6:.3g}M)"]
    for k in ("paper scene (47k)", "crater (47k)"):
        if k in cost:
            body += (f"\nCost per bead-step at {a.count / 1e6:.3g} M beads / {k}: {big / cost[k]:.2f} "
                     f"({big:.1f} against {cost[k]:.1f} ns); the kernels alone: {kbig / kern[k]:.2f} "
                     f"({kbig:.1f} against {kern[k]:.1f} ns).\n")
    cmd = harness.command("paper_segment", argv)
    arch = "x64" if a.arch == "cpu" else a.arch
    machine = harness.machine_line(arch, a.threads, "f64", info=info)
    path = harness.write_section("paper_segment", f"{arch}, {a.count:,} beads, {a.steps} steps", body, cmd, machine,
                                 "The paper's scene at full size on the CPU", out=a.results)
    print(body)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
