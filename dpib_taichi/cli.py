"""The ``dpib`` command line: parses arguments, calls the library, maps its errors to exit codes.

    dpib run SCENE.toml [--arch ...] [--out DIR] [--set KEY=VALUE ...] [--resume] [--force] [--quiet]
    dpib prepare SCENE.toml [--arch ...] [--out DIR] [--set KEY=VALUE ...] [--resume] [--force] [--quiet]
    dpib check SCENE.toml [--set KEY=VALUE ...]
    dpib render RUN.h5 [--every N] [--camera side|oblique|top]
                [--colour velocity_z|speed|height|radius] [--width W --height H] [--force] [--out DIR]
    dpib plot RUN.h5|RUNS_DIR [--out DIR]
    dpib export RUN.h5 --format xdmf|lammps-dump [--out PATH]
    dpib sweep SCENE.toml|SWEEP.toml [--param KEY=[V1,V2,...] ...] [--set KEY=VALUE ...] [--out DIR]
               [--jobs N | --scheduler ADDRESS] [--arch ...] [--threads N] [--force] [--quiet]

Running is :mod:`dpib_taichi.runner`'s (``run_scene``, ``prepare_bed``), plotting
:mod:`dpib_taichi.analysis.plots`'s, sweeps :mod:`dpib_taichi.sweep`'s; nothing here but the
arguments and the exit codes: 0 done, 2 bad input (scene, options, existing run, an output
folder that cannot be written or is in use by another run), 3 the run failed (a guard, or
writing its output), 130 interrupted by Ctrl-C (SIGINT), 143 stopped by SIGTERM (both at a safe
point with a checkpoint written, or before stepping began with no new output).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys

from . import __version__
from .backend import ARCHES
from .errors import Interrupted, RunFailure, SceneError, Terminated, UsageError

EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_TERMINATED = 2, 3, 130, 128 + signal.SIGTERM


def _on_sigterm(signum, frame):
    """SIGTERM outside the stepping (which turns it into a stop at a safe point, as Ctrl-C):
    raised as Terminated, handled where a KeyboardInterrupt is."""
    raise Terminated()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dpib", description="DP-IB simulation of intruders in granular beds")
    p.add_argument("--version", action="version", version=f"dpib_taichi {__version__}")
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run", help="run a scene; writes DIR/run.h5")
    r.add_argument("scene")
    r.add_argument("--arch", default="cpu", choices=ARCHES)
    r.add_argument("--out", default=None, help="output folder (default runs/<scene name>)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key, e.g. --set contact.k_n=200 (TOML syntax)")
    r.add_argument("--resume", action="store_true", help="continue from the run file's checkpoint")
    r.add_argument("--force", action="store_true", help="overwrite an existing run")
    r.add_argument("--quiet", action="store_true")
    r.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    r.add_argument("--unsafe", action="store_true",
                   help="run past the DEM step limits (t_c/8) with a warning; the run-time guards still stop it")
    pr = sub.add_parser("prepare", help="run a bed-preparation scene (fill, fluidize, defluidize, settle) "
                                          "and save the settled bed to DIR/bed.h5 for particles.from")
    pr.add_argument("scene")
    pr.add_argument("--arch", default="cpu", choices=ARCHES)
    pr.add_argument("--out", default=None, help="output folder (default runs/<scene name>)")
    pr.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    pr.add_argument("--resume", action="store_true")
    pr.add_argument("--force", action="store_true")
    pr.add_argument("--quiet", action="store_true")
    pr.add_argument("--threads", type=int, default=None)
    c = sub.add_parser("check", help="validate a scene and print its derived quantities")
    c.add_argument("scene")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--unsafe", action="store_true", help="report the DEM step limits as warnings")
    rd = sub.add_parser("render", help="re-render a run file's snapshots into PNG frames and a video")
    rd.add_argument("run", help="a run file (run.h5)")
    rd.add_argument("--every", type=int, default=1, help="every N-th snapshot (the last always)")
    rd.add_argument("--camera", default=None, choices=["side", "oblique", "top"],
                    help="camera preset (default: the run's [render] camera, else oblique)")
    rd.add_argument("--colour", "--color", dest="colour", default=None,
                    choices=["velocity_z", "speed", "height", "radius", "voidage"],
                    help="bead colour (default: the run's [render] colour_by, else velocity_z)")
    rd.add_argument("--width", type=int, default=None, help="frame width, px (default: [render] or 640)")
    rd.add_argument("--height", type=int, default=None, help="frame height, px (default: [render] or 480)")
    rd.add_argument("--force", action="store_true", help="redraw frames that exist")
    rd.add_argument("--out", default=None, help="output folder (default <run folder>/render_<camera>_<colour>)")
    rd.add_argument("--arch", default="cpu", choices=ARCHES)
    rd.add_argument("--fps", type=float, default=20.0, help="video frames per second")
    rd.add_argument("--quiet", action="store_true")
    pl = sub.add_parser("plot", help="figures of a run file or of a folder of runs (PNG)")
    pl.add_argument("runs", help="a run file, or a folder holding run files (*/run.h5, *.h5)")
    pl.add_argument("--out", default=None, help="output folder (default <run folder>/plots)")
    ex = sub.add_parser("export", help="XDMF sidecar or LAMMPS text dump of a run file")
    ex.add_argument("run", help="a run file (run.h5)")
    ex.add_argument("--format", required=True, choices=["xdmf", "lammps-dump"])
    ex.add_argument("--out", default=None, help="output file (default <run>.xdmf or <run>.dump)")
    sw = sub.add_parser("sweep", help="run a scene over a grid of key values, one run folder per point; "
                                      "writes DIR/summary.csv and DIR/plots (see dpib_taichi/sweep.py)")
    sw.add_argument("scene", help="a scene file, or a sweep file (scene = ..., [set], [param])")
    sw.add_argument("--param", dest="params", action="append", default=[], metavar="KEY=[V1,V2,...]",
                    help="a swept key and its values (a TOML list), e.g. --param contact.e_n=[0.5,0.9]; "
                         "several --param make a grid")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scene key for every point (as dpib run --set)")
    sw.add_argument("--out", default=None, help="sweep folder (default runs/<scene name>_sweep)")
    sw.add_argument("--jobs", "-j", type=int, default=1, help="points run at once on this machine (default 1)")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the points on this Dask scheduler (needs the 'dask' extra), e.g. tcp://host:8786")
    sw.add_argument("--arch", default="cpu", choices=ARCHES)
    sw.add_argument("--threads", type=int, default=None,
                    help="CPU threads per point (default: all cores, or cores/jobs with --jobs)")
    sw.add_argument("--force", action="store_true", help="rerun every point from the start")
    sw.add_argument("--quiet", action="store_true")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (main() called from a thread)
        pass
    try:
        if args.verb == "check":
            return cmd_check(args)
        if args.verb == "run":
            return cmd_run(args)
        if args.verb == "prepare":
            return cmd_prepare(args)
        if args.verb == "render":
            return cmd_render(args)
        if args.verb == "plot":
            return cmd_plot(args)
        if args.verb == "export":
            return cmd_export(args)
        if args.verb == "sweep":
            return cmd_sweep(args)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RunFailure as exc:
        print(f"\nrun failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except Interrupted as exc:  # the Simulation has said where it stopped
        return 128 + exc.signum
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM before stepping began (loading, compiling, a bed)
        code = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        what = "terminated (SIGTERM)" if code == EXIT_TERMINATED else "interrupted"
        print(f"\n{what} before the run began stepping (loading, compiling or preparing its bed; a "
              "bed is cached only once complete): no new output; an earlier run.h5 there is left as it "
              "was (with --resume: cut back to its checkpoint, resumable as before)", file=sys.stderr)
        return code
    return 0


def cmd_check(args) -> int:
    from .scene.load import describe, load_scene
    from .sweep import build_spec, make_points, read_spec, validate_points
    if os.path.isfile(args.scene) and read_spec(args.scene) is not None:  # a sweep file: every point, the first in full
        spec = build_spec(args.scene, sets=args.overrides)
        points = make_points(spec)
        scenes = validate_points(spec, points)
        print(f"sweep            {args.scene}: {len(points)} point(s) of {spec.scene}, all valid")
        for p, sc in zip(points, scenes):
            dd = sc.derived
            print(f"  {p.folder:<28s} {dd['n_beads']} beads, {dd['end_steps']} steps, dt = {dd['dt']:.4g} s")
        print(describe(scenes[0]))
        return 0
    scene = load_scene(args.scene, args.overrides, unsafe=args.unsafe)
    for w in scene.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(describe(scene))
    from .output.space import host_bytes
    from .scene.report import mib
    fields, host = int(scene.derived["memory_bytes"]), host_bytes(scene)
    print(f"host memory      {mib(host)} MiB beyond the fields at a flush (Python and Taichi, the output's "
          f"copies); on the CPU about {mib(fields + host)} MiB in all at the peak")
    return 0


def cmd_run(args) -> int:
    from .runner import run_scene
    run_scene(args.scene, args.out, overrides=args.overrides, arch=args.arch, threads=args.threads,
              resume=args.resume, force=args.force, unsafe=args.unsafe, quiet=args.quiet)
    return 0


def cmd_prepare(args) -> int:
    from .runner import prepare_bed
    prepare_bed(args.scene, args.out, overrides=args.overrides, arch=args.arch, threads=args.threads,
                resume=args.resume, force=args.force, quiet=args.quiet)
    return 0


# ------------------------------------------------------------------ render, plot, export
def cmd_render(args) -> int:
    from .render.offline import OfflineError, render_run, run_settings
    try:
        run_settings(args.run)  # clear errors before Taichi starts
    except OfflineError as exc:
        raise UsageError(str(exc)) from None
    from . import backend
    try:
        backend.init(args.arch, "f64")
    except backend.BackendError as exc:
        raise UsageError(str(exc)) from None
    try:
        render_run(args.run, out=args.out, every=args.every, camera=args.camera, colour=args.colour,
                   width=args.width, height=args.height, force=args.force, fps=args.fps,
                   log=(lambda *a, **k: None) if args.quiet else print)
    except OfflineError as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_plot(args) -> int:
    from .analysis.plots import plot_runs
    for p in plot_runs(args.runs, args.out):
        print(f"wrote {p}")
    return 0


def cmd_export(args) -> int:
    from .output.export import ExportError, export
    try:
        path = export(args.run, args.format, args.out)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path}")
    return 0


def cmd_sweep(args) -> int:
    """`dpib sweep`: the points run as `dpib run` subprocesses (dpib_taichi/sweep.py).

    Exit 0 when every point finished, 2 bad input (nothing run), 3 a point not finished,
    130 interrupted (Ctrl-C), 143 stopped by SIGTERM (the running points checkpoint either way).
    """
    from .sweep import sweep
    return sweep(args.scene, params=args.params, sets=args.overrides, out=args.out, jobs=args.jobs,
                 scheduler=args.scheduler, arch=args.arch, threads=args.threads, force=args.force,
                 quiet=args.quiet)
