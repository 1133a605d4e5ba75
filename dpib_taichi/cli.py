"""The ``dpib`` command line (DESIGN section 6): run and check scenes, render, plot, export.

    dpib run SCENE.toml [--arch ...] [--out DIR] [--set KEY=VALUE ...] [--resume] [--force] [--quiet]
    dpib check SCENE.toml [--set KEY=VALUE ...]
    dpib render RUN.h5 [--every N] [--camera side|oblique|top]
                [--colour velocity_z|speed|height|radius] [--width W --height H] [--force] [--out DIR]
    dpib plot RUN.h5|RUNS_DIR [--out DIR]
    dpib export RUN.h5 --format xdmf|lammps-dump [--out PATH]
    dpib sweep SCENE.toml|SWEEP.toml [--param KEY=[V1,V2,...] ...] [--set KEY=VALUE ...] [--out DIR]
               [--jobs N | --scheduler ADDRESS] [--arch ...] [--threads N] [--force] [--quiet]

Exit codes: 0 done, 2 bad input (scene, options, existing run), 3 the run
failed a guard, 130 interrupted (Ctrl-C, checkpoint written).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys

from . import __version__
from .errors import RunFailure, SceneError, UsageError

EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED = 2, 3, 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dpib", description="DP-IB simulation of intruders in granular beds")
    p.add_argument("--version", action="version", version=f"dpib_taichi {__version__}")
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run", help="run a scene; writes DIR/run.h5")
    r.add_argument("scene")
    r.add_argument("--arch", default="cpu", choices=["cpu", "gpu", "cuda", "vulkan", "metal"])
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
    pr.add_argument("--arch", default="cpu", choices=["cpu", "gpu", "cuda", "vulkan", "metal"])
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
    rd.add_argument("--arch", default="cpu", choices=["cpu", "gpu", "cuda", "vulkan", "metal"])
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
    sw.add_argument("--arch", default="cpu", choices=["cpu", "gpu", "cuda", "vulkan", "metal"])
    sw.add_argument("--threads", type=int, default=None,
                    help="CPU threads per point (default: all cores, or cores/jobs with --jobs)")
    sw.add_argument("--force", action="store_true", help="rerun every point from the start")
    sw.add_argument("--quiet", action="store_true")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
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
    except KeyboardInterrupt:  # Ctrl-C before stepping began (loading, compiling, preparing a bed)
        print("\ninterrupted before the run began stepping (loading, compiling or preparing its bed; a "
              "bed is cached only once complete): no new output; an earlier run.h5 there is left as it "
              "was (with --resume: cut back to its checkpoint, resumable as before)", file=sys.stderr)
        return EXIT_INTERRUPTED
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
    scene = load_scene(args.scene, args.overrides, unsafe=getattr(args, "unsafe", False))
    for w in scene.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(describe(scene))
    return 0


def _comparable(data: dict) -> dict:
    import copy
    d = copy.deepcopy(data)
    d.get("time", {}).pop("end", None)
    return d


def cmd_run(args) -> int:
    import numpy as np

    from .scene.load import derived_attrs, describe, load_scene
    if not args.resume:
        _ensure_prepared_bed(args)
    unsafe = getattr(args, "unsafe", False)
    scene = load_scene(args.scene, args.overrides, place=not args.resume, unsafe=unsafe)
    for w in scene.warnings:
        print(f"warning: {w}", file=sys.stderr)
    out = args.out or os.path.join("runs", scene.name)
    path = os.path.join(out, "run.h5")
    if args.resume and args.force:
        raise UsageError("--resume and --force exclude each other")
    if args.resume:
        if not os.path.exists(path):
            raise UsageError(f"--resume: no run file at {path}")
        from .output.runfile import read_checkpoint
        try:
            ck, attrs = read_checkpoint(path)
        except (OSError, KeyError) as exc:
            raise UsageError(f"--resume: cannot read a checkpoint from {path} ({exc})") from None
        from .scene.load import load_scene as _ls
        stored = _ls(args.scene, text=str(attrs["scene"]), name=scene.name, place=False, unsafe=unsafe)  # relative paths from the scene file
        if _comparable(stored.data) != _comparable(scene.data):
            raise UsageError(f"--resume: the scene differs from the one {path} was run with "
                             "(only time.end may change on resume)")
    elif os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out}: exists and is not a folder")
    elif os.path.isdir(path):
        raise UsageError(f"{path} is a folder, not a run file; refusing to replace it")
    elif os.path.exists(path):
        if not args.force:
            raise UsageError(f"{path} exists; refusing to overwrite it (use --force to replace it, "
                             "--resume to continue it, or --out for another folder)")
    from . import backend
    try:
        arch = backend.init(args.arch, scene.data["time"]["precision"], args.threads)
    except backend.BackendError as exc:
        raise UsageError(str(exc)) from None
    import taichi as ti

    from .model import build
    from .output.runfile import RunWriter, truncate_after
    from .simulation import Simulation
    if not args.quiet:
        print(describe(scene))
        print(f"arch             {arch}")
        print(f"output           {path}")
    model = build(scene)
    hooks = []
    if scene.has("render"):  # only then is anything of the renderer imported or compiled
        from .render.live import LiveRender
        live = LiveRender(model, scene, out, log=(lambda *a, **k: None) if args.quiet else print)
        if not args.resume:
            live.clear()
        hooks.append(live)
    if args.resume:
        dd = scene.derived
        truncate_after(path, float(ck["time"]), int(ck["step"]), dd["series_steps"], dd["snapshot_steps"])
        model.set_state(ck)
        writer = RunWriter(path, create=False)
        sim = Simulation(model, writer, quiet=args.quiet, hooks=hooks)
        sim.prior_wall = float(attrs.get("wall_seconds", 0.0))
        fresh = False
    else:  # (an old run.h5 under --force is replaced at the first flush, not before)
        os.makedirs(out, exist_ok=True)
        attrs = dict(scene=scene.text, version=__version__, taichi_version=".".join(map(str, ti.__version__)),
                     arch=arch, precision=scene.data["time"]["precision"],
                     threads=args.threads if args.threads else 0, steps=0, sim_time=0.0,
                     wall_seconds=0.0, compile_seconds=0.0, name=scene.name, unsafe=bool(unsafe))
        attrs.update({f"derived.{k}": v for k, v in derived_attrs(scene).items()})
        if "bed_surface" in scene.derived:  # the depth origin of the analysis (analysis.kinematics)
            attrs["bed_surface"] = float(scene.derived["bed_surface"])
        writer = RunWriter(path, attrs)
        model.start()
        sim = Simulation(model, writer, quiet=args.quiet, hooks=hooks)
        fresh = True
    if not fresh:  # the resumed scene's text (time.end may have changed), as late as can be
        writer.flush(None, dict(scene=scene.text, status="running"))
    status = sim.run(fresh=fresh)
    if status == "interrupted":
        return EXIT_INTERRUPTED
    if not args.quiet:
        rate = model.dem.n[None] * max(model.step_index, 1) / max(sim.wall_seconds, 1e-9)
        print(f"finished: {model.step_index} steps, t = {model.time:.6g} s, "
              f"{sim.wall_seconds:.2f} s stepping ({rate:.3g} particle-steps/s), "
              f"{sim.compile_seconds:.2f} s first step (compile)")
    if scene.data["output"]["plots"]:
        plots = os.path.join(out, "plots")
        written = None
        if scene.has("intruder"):
            from .analysis.kinematics import NoContact
            from .analysis.plots import plot_run
            try:
                written = plot_run(path, plots)
            except NoContact as exc:
                if not args.quiet:
                    print(f"note: {path}: no intruder plots, their clock starts at the first contact "
                          f"({exc}); plotting its /series diagnostics instead")
        if written is None:
            written = plot_series(path, plots)
        if not args.quiet:
            print(f"plots            {len(written)} PNG files in {plots}")
    return 0


def _ensure_prepared_bed(args):
    """With particles.prepare, make sure its bed is in the cache (prepared here when not)."""
    from .scene.load import load_scene
    dry = load_scene(args.scene, args.overrides, place=False, unsafe=getattr(args, "unsafe", False))
    prep = dry.data["particles"].get("prepare")
    if prep:
        from . import bedcache
        base = os.path.dirname(args.scene)
        bedcache.ensure_bed(bedcache.resolve(prep, base), arch=args.arch, threads=args.threads,
                            log=(lambda *a, **k: None) if args.quiet else print)


def prepare_bed(scene_path: str, out: str, arch: str = "cpu", threads=None, quiet: bool = True) -> int:
    """`dpib prepare SCENE --out OUT --force` as a function (used by the bed cache)."""
    ns = argparse.Namespace(scene=scene_path, arch=arch, out=out, overrides=[], resume=False, force=True,
                            quiet=quiet, threads=threads)
    rc = cmd_prepare(ns)
    if rc == EXIT_INTERRUPTED:  # Ctrl-C in the preparation: the run that asked for the bed stops too
        raise KeyboardInterrupt
    if rc != 0:
        raise RunFailure(f"preparing the bed {scene_path} stopped with exit code {rc}")
    return rc


def cmd_prepare(args) -> int:
    """`dpib run` of the scene, then the settled bed -> DIR/bed.h5 with its report.

    bed.h5 holds /snapshots/000000/particles/{position, velocity, angular_velocity, radius}
    (the run's last snapshot, velocities as they are) and root attributes scene, bed_height,
    flatness, solid_fraction, beads, source_run, so `particles.from = "DIR/bed.h5"` reads it.
    """
    import h5py
    import numpy as np

    from .analysis.bed import bed_report
    from .scene.toml_text import loads
    rc = cmd_run(args)
    if rc != 0:
        return rc
    from .scene.load import load_scene
    out = args.out or os.path.join("runs", load_scene(args.scene, args.overrides, place=False).name)
    run = os.path.join(out, "run.h5")
    with h5py.File(run, "r") as f:
        last = sorted(f["snapshots"].keys())[-1]
        g = f["snapshots"][last]["particles"]
        arrays = {k: np.asarray(g[k]) for k in ("position", "velocity", "angular_velocity", "radius")}
        kept = arrays["radius"] > 0.0  # beads that left through an open face are not part of the bed
        arrays = {k: v[kept] for k, v in arrays.items()}
        scene_text = str(f.attrs["scene"])
        t_last = float(f["snapshots"][last].attrs["time"])
    box = loads(scene_text)["domain"]["size"]
    rep = bed_report(arrays["position"], arrays["radius"], box)
    bed = os.path.join(out, "bed.h5")
    tmp = bed + ".tmp"
    with h5py.File(tmp, "w") as f:
        s = f.create_group("snapshots/000000")
        s.attrs["time"] = t_last
        p = s.create_group("particles")
        for k, v in arrays.items():
            p.create_dataset(k, data=v)
        f.attrs["scene"] = scene_text
        f.attrs["source_run"] = os.path.abspath(run)
        for k in ("beads", "bed_height", "flatness", "solid_fraction"):
            f.attrs[k] = rep[k]
    os.replace(tmp, bed)
    v = np.linalg.norm(arrays["velocity"], axis=1)
    print(f"bed              {bed}: {rep['beads']} beads, surface at {rep['bed_height']:.5g} m, flat within "
          f"{rep['flatness']:.3g} m ({rep['flatness_in_diameters']:.2f} d), interior solid fraction "
          f"{rep['solid_fraction']:.4f}, max bead speed {v.max():.3g} m/s")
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


def _run_files(target: str) -> list:
    if os.path.isfile(target):
        return [target]
    if os.path.isdir(target):
        import glob
        found = sorted(set(glob.glob(os.path.join(target, "*", "run.h5")) + glob.glob(os.path.join(target, "*.h5"))))
        if not found:
            raise UsageError(f"{target}: no run files in it (looked for */run.h5 and *.h5)")
        return found
    raise UsageError(f"{target}: no such run file or folder")


def plot_series(run: str, out_dir: str, prefix: str = "series_", dpi: int = 120) -> list:
    """The /series diagnostics of a run file (kinetic energy, max overlap, elastic
    energy against time), one PNG each; returns the paths."""
    import h5py
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with h5py.File(run, "r") as f:
        if "series" not in f or "time" not in f["series"]:
            raise UsageError(f"{run}: no /series/time in the run file")
        g = f["series"]
        t = np.asarray(g["time"])
        cols = {k: np.asarray(g[k]) for k in ("kinetic_energy", "max_overlap", "elastic_energy") if k in g}
        name = str(f.attrs.get("name", os.path.basename(os.path.dirname(os.path.abspath(run)))))
    labels = {"kinetic_energy": ("kinetic energy (J)", True),
              "max_overlap": ("largest overlap (fraction of the smaller diameter)", False),
              "elastic_energy": ("elastic energy in the contacts (J)", True)}
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for k, y in cols.items():
        fig = Figure(figsize=(6.0, 4.0), layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.plot(t, y, lw=1.2)
        label, logy = labels[k]
        if logy and np.all(y[1:] > 0) and y.size > 1:
            ax.set_yscale("log")
        ax.set_xlabel("time t (s)")
        ax.set_ylabel(label)
        ax.set_title(f"{name}: {k.replace('_', ' ')}")
        ax.grid(alpha=0.3)
        p = os.path.join(out_dir, f"{prefix}{k}.png")
        fig.savefig(p, dpi=dpi)
        paths.append(p)
    return paths


def cmd_plot(args) -> int:
    import h5py

    runs = _run_files(args.runs)
    with_intruder, dem_only = [], []
    for r in runs:
        try:
            with h5py.File(r, "r") as f:
                (with_intruder if "intruder" in f else dem_only).append(r)
        except OSError as exc:
            raise UsageError(f"{r}: not a readable HDF5 run file ({exc})") from None
    base = args.runs if os.path.isdir(args.runs) else os.path.dirname(os.path.abspath(args.runs))
    out = args.out or os.path.join(base, "plots")
    written = []
    series_only = []  # intruder runs that ended before the first contact
    if with_intruder:
        from .analysis.kinematics import NoContact, load_run, run_kinematics
        from .analysis.plots import plot_run, plot_sweep
        kins = []
        for r in with_intruder:
            try:
                kins.append(run_kinematics(load_run(r)))
            except NoContact as exc:  # its analysis clock starts at the first contact
                print(f"note: {r}: no intruder plots ({exc}); plotting its /series diagnostics instead")
                series_only.append(r)
        if len(kins) == 1 and not os.path.isdir(args.runs):
            written += plot_run(kins[0], out)
        elif kins:
            written += plot_sweep(kins, out)
    for r in dem_only:
        print(f"note: {r} has no /intruder group (a DEM-only run): plotting its /series "
              "diagnostics (kinetic energy, max overlap, elastic energy) instead")
    for r in sorted(dem_only + series_only, key=runs.index):
        stem = (os.path.basename(os.path.dirname(os.path.abspath(r))) if os.path.basename(r) == "run.h5"
                else os.path.splitext(os.path.basename(r))[0])
        prefix = "series_" if len(runs) == 1 else f"{stem}_series_"
        written += plot_series(r, out, prefix=prefix)
    for p in written:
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
    130 interrupted.
    """
    from .sweep import sweep
    return sweep(args.scene, params=args.params, sets=args.overrides, out=args.out, jobs=args.jobs,
                 scheduler=args.scheduler, arch=args.arch, threads=args.threads, force=args.force,
                 quiet=args.quiet)
