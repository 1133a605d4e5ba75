"""The crater step of a baseline revision and of this checkout, timed in one process, in pairs.

    python -m benchmarks.step_ab --baseline REV [--precision f64 mixed] [--base-precision f64]
                                 [--segments 30] [--steps 20] [--threads N] [--out DIR]

Why in one process: on a shared or virtual machine the speed drifts by 10-20% from one minute
to the next, more than most changes of a kernel. Here both versions step the same scene side by
side, segment by segment, so a drift hits both members of a pair alike; the figure is the
median of the per-segment ratios (and their quartiles), which a drift slower than a segment
leaves alone.

How: the package of --baseline (``git archive``) is imported under another name (dpib_base;
the package imports itself by relative imports only) beside this checkout's dpib_taichi, in
one Taichi runtime (f64 default float; a "mixed" model only allocates its "low" fields in f32,
so the two precisions can share the runtime). Each builds its own scenes/crater.toml (47,296 1 mm beads,
16^3 gas cells, the 12 mm sphere at 1 m/s), steps it to the impact (``--warm`` DEM steps, with
the compilation), then the two alternate: ``--steps`` fused DEM steps (Model.advance, the
production path, flow steps and list builds included) of one, then of the other, the order
rotated every segment, a sync after each; with two precisions of this checkout, three models
take turns and each is paired with the baseline's segment of the same round. Both follow nearly the same trajectory (their bits
may differ), so the pairs compare like phases of the impact.

The CPU target of the production-scale work: this checkout in mixed precision at least 1.3x
faster than f64 at 40a4d3f.

Writes the section "Crater step, paired in one process" of benchmarks/results/coupled_step.md.
"""
from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import tempfile
import time

from benchmarks import harness

SCENE = str(harness.ROOT / "scenes" / "crater.toml")


def load_base(rev: str, dest: str):
    """The baseline's package, imported as dpib_base from dest (its scenes beside it)."""
    harness.export_revision(rev, dest, ("dpib_taichi", "scenes"))
    os.rename(os.path.join(dest, "dpib_taichi"), os.path.join(dest, "dpib_base"))
    sys.path.insert(0, dest)
    return importlib.import_module("dpib_base")


def model_of(pkg: str, precision: str, scene: str):
    """A started model of ``scene`` built with the package ``pkg`` at ``precision``."""
    load = importlib.import_module(pkg + ".scene.load")
    model = importlib.import_module(pkg + ".model")
    backend = importlib.import_module(pkg + ".backend")
    settings = backend._state["settings"]
    backend._state["settings"] = (settings[0], precision, *settings[2:])  # the "low" fields' type
    sc = load.load_scene(scene, [f'time.precision="{precision}"'], place=True)
    m = model.build(sc)
    m.start()
    return m


def main(argv=None) -> int:
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="git revision to compare against (the target's: 40a4d3f)")
    ap.add_argument("--precision", nargs="+", default=["f64", "mixed"], choices=("f64", "mixed"),
                    help="this checkout's precisions")
    ap.add_argument("--base-precision", default="f64", choices=("f64", "mixed"),
                    help="the baseline's precision (mixed only where the baseline has it)")
    ap.add_argument("--warm", type=int, default=100, help="DEM steps before the timing (the impact starts near 50)")
    ap.add_argument("--segments", type=int, default=30)
    ap.add_argument("--steps", type=int, default=20, help="DEM steps per segment")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    base_rev, this_rev = harness.revision(a.baseline), harness.revision("HEAD")
    harness.init("cpu", "f64", threads=a.threads)
    import taichi as ti

    from dpib_taichi import backend
    with tempfile.TemporaryDirectory() as tmp:
        load_base(base_rev, tmp)
        importlib.import_module("dpib_base.backend")._state = dict(backend._state)  # one Taichi runtime
        runs = {"base": model_of("dpib_base", a.base_precision, os.path.join(tmp, "scenes", "crater.toml"))}
        for p in a.precision:
            runs[p] = model_of("dpib_taichi", p, SCENE)
        for m in runs.values():
            m.advance(a.warm)
        ti.sync()
        secs = {k: [] for k in runs}
        keys = list(runs)
        for s in range(a.segments):
            for k in keys[s % len(keys):] + keys[:s % len(keys)]:
                t0 = time.perf_counter()
                runs[k].advance(a.steps)
                ti.sync()
                secs[k].append(time.perf_counter() - t0)
        beads = int(runs["base"].dem.n[None])
    ns = {k: 1e9 * statistics.median(v) / (a.steps * beads) for k, v in secs.items()}
    rows = [[f"baseline {base_rev} {a.base_precision}", f"{ns['base']:.1f}", "", ""]]
    for p in a.precision:
        ratios = sorted(b / t for b, t in zip(secs["base"], secs[p]))
        q = statistics.quantiles(ratios, n=4)
        rows.append([f"this {this_rev} {p}", f"{ns[p]:.1f}", f"{statistics.median(ratios):.3f}",
                     f"{q[0]:.3f} - {q[2]:.3f}"])
    body = (f"Baseline {base_rev} in {a.base_precision}, this checkout {this_rev} in {', '.join(a.precision)}: "
            f"scenes/crater.toml ({beads} beads), {a.segments} alternating segments of {a.steps} fused DEM "
            f"steps after {a.warm} (the impact; flow steps and list builds included), one process "
            "(benchmarks/step_ab.py).\n\n"
            + harness.markdown_table(
                ["run", "ns / bead-step, median segment", "paired speed-up (baseline / this), median",
                 "quartiles"], rows))
    machine = harness.machine_line(threads=a.threads)
    path = harness.write_section("coupled_step", "Crater step, paired in one process", body,
                                 harness.command("step_ab", argv), machine, out=a.out)
    print(body)
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
