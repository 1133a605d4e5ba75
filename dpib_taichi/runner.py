"""Running scenes from Python: the driver below the ``dpib`` command line.

    from dpib_taichi.runner import run_scene
    path = run_scene("scenes/crater.toml", out="runs/crater")   # -> "runs/crater/run.h5"

:func:`run_scene` validates the scene, makes sure a prepared bed it names is in the cache
(:func:`ensure_bed`), builds the Model, writes the run file (or continues it with
``resume=True``), steps it to the scene's end and draws the plots the scene asks for.
:func:`prepare_bed` runs a bed-preparation scene the same way and saves its settled bed.

Before anything is compiled: the scene is validated (sizes the machine cannot hold
included), the output folder is created and written to once (a path under a file, read-only
or without permission is refused), it is locked for the life of the run (one run per folder:
:mod:`dpib_taichi.output.lock`), and the run's estimated output must fit its disk
(:mod:`dpib_taichi.output.space`).

Outcomes other than a finished run are exceptions (:mod:`dpib_taichi.errors`), which the
command line maps to its exit codes: SceneError and UsageError (bad input, nothing run),
RunFailure (a guard stopped the run, or OutputError: writing its output failed; the run file
keeps its last good checkpoint), Interrupted (Ctrl-C or SIGTERM stopped it at a safe point,
checkpoint written: ``resume=True`` continues it). A Ctrl-C before stepping begins (loading,
compiling, preparing a bed) raises KeyboardInterrupt (a SIGTERM under the command line,
errors.Terminated) and leaves any earlier run file as it was.
"""
from __future__ import annotations

import copy
import os
import sys
import tempfile

from . import __version__, bedcache
from .errors import Interrupted, OutputError, UsageError
from .output.lock import FolderLock, held_by
from .output.space import check_room
from .scene.load import derived_attrs, describe, load_scene


def _quiet_log(*args, **kwargs):
    pass


def run_scene(scene: str, out: str | None = None, *, overrides=(), arch: str = "cpu",
              threads: int | None = None, resume: bool = False, force: bool = False,
              unsafe: bool = False, quiet: bool = False) -> str:
    """Run the scene file ``scene`` into the folder ``out`` (default ``runs/<scene name>``).

    overrides: ``["key.path=value", ...]`` in TOML syntax, applied over the file; arch: one of
    :data:`dpib_taichi.backend.ARCHES`; threads: CPU threads (None: all cores); resume:
    continue ``out/run.h5`` from its checkpoint (only ``time.end`` may differ); force: replace
    an existing run (run.h5 with its snapshot and checkpoint files, at the new run's first write,
    not before); unsafe: run past the DEM
    step limits with a warning. Returns the path of the run file.
    """
    scene_path = os.fspath(scene)
    log = _quiet_log if quiet else print
    if resume and force:
        raise UsageError("--resume and --force exclude each other")
    dry = load_scene(scene_path, overrides, place=False, unsafe=unsafe)  # every check but the placement
    _check_gpu_memory(dry, arch)
    out = out or os.path.join("runs", dry.name)
    path = os.path.join(out, "run.h5")
    if resume and not os.path.exists(path):
        raise UsageError(f"--resume: no run file at {path}")
    if not resume:
        _check_output(out, path, force)
    created = not os.path.exists(out)
    make_output_folder(out)
    lock = FolderLock(out)  # one run per folder, from here to the end of this call
    try:
        return _run_locked(scene_path, dry, out, path, overrides, arch, threads, resume, unsafe, quiet, log)
    finally:
        lock.release()
        if created and os.listdir(out) == [os.path.basename(lock.path)]:  # refused before writing: no trace
            try:
                os.remove(lock.path)
                os.rmdir(out)
            except OSError:
                pass


def _run_locked(scene_path, dry, out, path, overrides, arch, threads, resume, unsafe, quiet, log) -> str:
    """run_scene's work once the output folder is checked and locked."""
    if not resume:
        ensure_scene_bed(scene_path, dry, arch, threads, log)
    sc = load_scene(scene_path, overrides, place=not resume, unsafe=unsafe)
    for w in sc.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if resume:
        ck, attrs = _checkpoint_for_resume(scene_path, sc, path, unsafe)
    check_room(sc, out, path)
    from . import backend
    try:
        arch_used = backend.init(arch, sc.data["time"]["precision"], threads)
    except backend.BackendError as exc:
        raise UsageError(str(exc)) from None
    import taichi as ti

    from .model import build
    from .output.runfile import RunWriter, truncate_after
    from .simulation import Simulation
    log(describe(sc))
    log(f"arch             {arch_used}")
    log(f"output           {path}")
    model = build(sc)
    hooks = []
    if sc.has("render"):  # only then is anything of the renderer imported or compiled
        from .render.live import LiveRender
        live = LiveRender(model, sc, out, log=log)
        if not resume:
            live.clear()
        hooks.append(live)
    if resume:
        from .physics.dem.state import from_full_layout
        ck = from_full_layout(ck)  # a checkpoint of the earlier, all-slots layout
        missing = sorted(set(model.state()) - set(ck))
        if missing:  # a run file of another checkpoint layout: refused before anything is cut
            raise UsageError(f"--resume: the checkpoint in {path} lacks {', '.join(missing)} (written by "
                             f"dpib_taichi {attrs.get('version', '?')}, this is {__version__}); rerun it "
                             "without --resume")
        dd = sc.derived
        truncate_after(path, float(ck["time"]), int(ck["step"]), dd["series_steps"], dd["snapshot_steps"])
        model.set_state(ck)
        writer = RunWriter(path, create=False)
        sim = Simulation(model, writer, quiet=quiet, hooks=hooks)
        sim.prior_wall = float(attrs.get("wall_seconds", 0.0))
        sim.restore(ck)
        # the resumed scene's text (time.end may have changed), as late as can be
        writer.flush(None, dict(scene=sc.text, status="running"))
    else:  # (an old run under force, run.h5, snapshots/ and checkpoint.h5, is removed at the first flush, not before)
        attrs = dict(scene=sc.text, version=__version__, taichi_version=".".join(map(str, ti.__version__)),
                     arch=arch_used, precision=sc.data["time"]["precision"],
                     threads=threads if threads else 0, steps=0, sim_time=0.0,
                     wall_seconds=0.0, compile_seconds=0.0, name=sc.name, unsafe=bool(unsafe))
        attrs.update({f"derived.{k}": v for k, v in derived_attrs(sc).items()})
        if "bed_surface" in sc.derived:  # the depth origin of the analysis (analysis.kinematics)
            attrs["bed_surface"] = float(sc.derived["bed_surface"])
        writer = RunWriter(path, attrs)
        model.start()
        sim = Simulation(model, writer, quiet=quiet, hooks=hooks)
    if sim.run(fresh=not resume) == "interrupted":
        raise Interrupted(f"interrupted at step {model.step_index}, t = {model.time:.6g} s; "
                          f"checkpoint written to {path}", signum=sim.stop_signal)
    rate = model.dem.n[None] * max(model.step_index, 1) / max(sim.wall_seconds, 1e-9)
    log(f"finished: {model.step_index} steps, t = {model.time:.6g} s, "
        f"{sim.wall_seconds:.2f} s stepping ({rate:.3g} particle-steps/s), "
        f"{sim.compile_seconds:.2f} s first step (compile)")
    if sc.data["output"]["plots"]:
        try:
            _plots(path, os.path.join(out, "plots"), with_intruder=sc.has("intruder"), log=log)
        except OSError as exc:
            raise OutputError(f"{(exc.strerror or str(exc)).lower()} writing the plots of {path} "
                              f"({exc.filename or os.path.join(out, 'plots')}); the run file is complete") from None
    return path


def _resume_key(data: dict) -> dict:
    """The scene data that must match between a run file and its resume (all but time.end)."""
    d = copy.deepcopy(data)
    d.get("time", {}).pop("end", None)
    return d


def _checkpoint_for_resume(scene_path: str, sc, path: str, unsafe: bool):
    """(checkpoint, root attributes) of the run file to resume, after checking that its scene
    is this one (relative paths read from the scene file's folder)."""
    if not os.path.exists(path):
        raise UsageError(f"--resume: no run file at {path}")
    from .output.runfile import read_checkpoint
    try:
        ck, attrs = read_checkpoint(path)
    except (OSError, KeyError) as exc:
        raise UsageError(f"--resume: cannot read a checkpoint from {path} ({exc})") from None
    stored = load_scene(scene_path, text=str(attrs["scene"]), name=sc.name, place=False, unsafe=unsafe)
    if _resume_key(stored.data) != _resume_key(sc.data):
        raise UsageError(f"--resume: the scene differs from the one {path} was run with "
                         "(only time.end may change on resume)")
    return ck, attrs


def _check_gpu_memory(sc, arch: str):
    """For a GPU arch, the scene's memory estimate must fit the GPU (machine.gpu_memory; not
    checked where the GPU's memory cannot be told): UsageError (exit 2) naming both."""
    from .machine import gpu_memory
    gpu = gpu_memory(arch)
    need = int(sc.derived["memory_bytes"])
    if gpu is not None and need > gpu[0]:
        raise UsageError(f"--arch {arch}: the scene needs about {need / 2**30:.4g} GiB of memory, more than "
                         f"{gpu[1]} ({gpu[0] / 2**30:.4g} GiB); use fewer beads (particles.count, fill_height, "
                         "positions or from), fewer fluid.cells, time.precision = \"mixed\" or \"f32\", or --arch cpu")


def make_output_folder(out: str):
    """Create the output folder (and its parents) and make sure this process may write in it:
    UsageError (exit 2) with the path and the reason otherwise, before anything is compiled."""
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create the output folder ({_why(exc, out)})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot write in the output folder (permission denied)")
    try:
        fd, probe = tempfile.mkstemp(prefix=".dpib-write-test.", dir=out)
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in the output folder ({_why(exc, out)})") from None


def _why(exc: OSError, out: str) -> str:
    """An OSError in words, naming the path at fault when it is not ``out`` itself."""
    what = (exc.strerror or str(exc)).lower()
    where = exc.filename if exc.filename and os.fspath(exc.filename) != out else None
    if isinstance(exc, (NotADirectoryError, FileExistsError)):
        parent = out
        while parent and not os.path.exists(parent):
            parent = os.path.dirname(parent)
        if parent and not os.path.isdir(parent):
            return f"{parent} is a file, not a folder"
    return f"{what}: {where}" if where else what


def _check_output(out: str, path: str, force: bool):
    """A fresh run may write ``out/run.h5``: refuse a file in place of the folder, a folder in
    place of the run file, and an existing run file without force."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out}: exists and is not a folder")
    if os.path.isdir(path):
        raise UsageError(f"{path} is a folder, not a run file; refusing to replace it")
    if os.path.exists(path) and not force:
        held_by(out)  # a live run there is named first
        raise UsageError(f"{path} exists; refusing to overwrite it (use --force to replace it, "
                         "--resume to continue it, or --out for another folder)")


def _plots(path: str, plots: str, with_intruder: bool, log):
    """The run's figures: the paper's intruder plots, or its /series diagnostics for a run
    without an intruder or one that ended before the first contact."""
    from .analysis import plots as pl
    written = None
    if with_intruder:
        from .analysis.kinematics import NoContact
        try:
            written = pl.plot_run(path, plots)
        except NoContact as exc:
            log(f"note: {path}: no intruder plots, their clock starts at the first contact "
                f"({exc}); plotting its /series diagnostics instead")
    if written is None:
        written = pl.plot_series(path, plots)
    log(f"plots            {len(written)} PNG files in {plots}")


def ensure_scene_bed(scene_path: str, dry, arch: str = "cpu", threads: int | None = None, log=print):
    """With particles.prepare, make sure its bed is in the cache (prepared here when not), so that
    a run of the scene, here or in another process, finds it; dry: the scene loaded without
    placing its beads (scene.load.load_scene(..., place=False))."""
    prep = dry.data["particles"].get("prepare")
    if prep:
        ensure_bed(bedcache.resolve(prep, os.path.dirname(scene_path)), arch=arch, threads=threads, log=log)


def ensure_bed(prep_path: str, arch: str = "cpu", threads: int | None = None, log=print) -> str:
    """Path of the cached bed of the preparation scene ``prep_path``, prepared first when absent.

    The preparation runs in this process (Taichi initialised for its precision) as
    :func:`prepare_bed` does, in the folder ``<bed folder>.partial`` next to where the bed
    goes, renamed into place when complete (see :mod:`dpib_taichi.bedcache`); its run file
    stays next to the bed. The preparation holds the lock ``<bed folder>.lock`` from start to
    rename: another process that needs the same bed meanwhile waits for it instead of preparing
    it twice. A preparation that was stopped (Ctrl-C, SIGTERM, SIGKILL, the machine going
    down) is continued from its last checkpoint by the next process that needs the bed, bit
    for bit as if it had not stopped; one whose run file has no checkpoint to continue from is
    started again. A Ctrl-C during the preparation stops the caller too (KeyboardInterrupt).
    """
    import fcntl

    path = bedcache.bed_path(load_scene(prep_path))
    if os.path.exists(path):
        return path
    final = os.path.dirname(path)
    work = final + ".partial"
    os.makedirs(os.path.dirname(final), exist_ok=True)
    fd = os.open(final + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log(f"waiting for the bed {path}: another process is preparing it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # no flock on this file system: go on unlocked
            pass
        if os.path.exists(path):  # prepared while this process waited
            return path
        resume = os.path.exists(os.path.join(work, "run.h5"))
        log(f"preparing the bed {prep_path} -> {path} (cached for later runs)"
            + (f"; continuing the stopped preparation in {work}" if resume else ""))
        try:
            try:
                prepare_bed(prep_path, work, arch=arch, threads=threads, resume=resume, force=not resume,
                            quiet=True)
            except UsageError as exc:
                if not resume:
                    raise
                log(f"note: {work} cannot be continued ({exc}); preparing the bed again")
                prepare_bed(prep_path, work, arch=arch, threads=threads, force=True, quiet=True)
        except Interrupted:
            raise KeyboardInterrupt from None
        os.rename(work, final)
    finally:
        os.close(fd)
    return path


def prepare_bed(scene: str, out: str | None = None, *, overrides=(), arch: str = "cpu",
                threads: int | None = None, resume: bool = False, force: bool = False,
                quiet: bool = False) -> str:
    """Run a bed-preparation scene (:func:`run_scene`), then save its settled bed as
    ``out/bed.h5`` and print its report; returns the bed's path.

    bed.h5 holds /snapshots/000000/particles/{position, velocity, angular_velocity, radius}
    (the run's last snapshot, velocities as they are, beads that left through an open face
    dropped) and root attributes scene, bed_height, flatness, solid_fraction, beads,
    source_run, so that ``particles.from = "out/bed.h5"`` reads it.
    """
    import h5py
    import numpy as np

    from .analysis.bed import bed_report
    from .output.runfile import write_replacing
    from .scene.toml_text import loads
    run = run_scene(scene, out, overrides=overrides, arch=arch, threads=threads, resume=resume,
                    force=force, quiet=quiet)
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
    bed = os.path.join(os.path.dirname(run), "bed.h5")
    tmp = bed + ".tmp"

    def write():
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

    # as the run file's flushes: a failed HDF5 write cannot crash this process
    write_replacing(bed, write, f" (the bed); its run file {run} is complete", tmp=tmp)
    v = np.linalg.norm(arrays["velocity"], axis=1)
    print(f"bed              {bed}: {rep['beads']} beads, surface at {rep['bed_height']:.5g} m, flat within "
          f"{rep['flatness']:.3g} m ({rep['flatness_in_diameters']:.2f} d), interior solid fraction "
          f"{rep['solid_fraction']:.4f}, max bead speed {v.max():.3g} m/s")
    return bed
