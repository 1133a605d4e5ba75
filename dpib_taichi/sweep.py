"""Parameter sweeps (``dpib sweep``): one scene, any keys, one run folder per point.

    dpib sweep SCENE.toml --param KEY=[V1, V2, ...] [--param KEY2=[...]] [--set KEY=VALUE ...]
               [--out DIR] [--jobs N | --scheduler ADDRESS] [--arch ...] [--threads N] [--force]
    dpib sweep SWEEP.toml [same options]

What it does, and why this way:

- **Points.** Each ``--param`` gives a key and a TOML list of values; several keys make a
  grid (the cartesian product, the first key varying slowest). Point ``i`` is the scene
  with the ``--set`` overrides, then its swept values, applied exactly as ``dpib run --set``
  applies them. A ``--set`` on a swept key is refused (the swept value would silently win).
- **Validated first.** Every point's scene is loaded and validated (``load_scene`` with
  ``place=False``, as cheap as ``dpib check``) before anything runs, and existing run
  files are checked against their point's scene, so a bad value or a stale folder fails in
  a second with exit 2 instead of after hours of runs.
- **One folder and one process per point.** Point folders live under ``--out DIR``
  (default ``runs/<scene name>_sweep``) and are named from the swept keys and values only
  (``e_n=0.5``, ``velocity=0.18``, ``e_n=0.5__k_n=200`` for a grid; the last
  key component unless two swept keys share it; characters other than letters, digits and
  ``. _ + - =`` become ``_``; a name that repeats after that gets ``_2``, ``_3``), not from
  the point index, so adding a value to the list keeps the folders of the others. Each
  point is ``python -m dpib_taichi run SCENE --out FOLDER --set ... --quiet`` in its own
  subprocess: its own Taichi runtime, and a point that crashes (even a segfault) does not
  take the sweep down. The subprocess's output goes to ``FOLDER/sweep.log``; the folder
  then holds exactly what ``dpib run`` writes (``run.h5``, renders).
- **Resumable.** Run again with the same arguments: a point whose ``run.h5`` has
  ``status = "finished"`` is skipped; one that is ``running`` (killed) or ``interrupted``
  (Ctrl-C) continues from its checkpoint with ``dpib run --resume`` (bit for bit the same
  as an uninterrupted run on the same arch); one that ``failed: ...`` a guard is rerun from
  the start with ``--force`` (resuming would replay the same failure from its last good
  checkpoint; a fresh run is what one wants after fixing the cause). A finished point whose
  ``time.end`` differs from the request is resumed to the new end. A run file made with any
  other difference in its scene is refused (exit 2, the differing keys named) unless the
  sweep is given ``--force``, which reruns every point from scratch.
- **Where it runs.** ``--jobs N`` (default 1) points at a time on this machine
  (``concurrent.futures`` threads, each waiting on its subprocess); with N > 1 and no
  ``--threads`` each point gets ``cores // N`` CPU threads. ``--scheduler ADDRESS`` submits
  the same per-point function (:func:`run_point`) to a Dask cluster
  (``dask.distributed.Client(ADDRESS)``); it needs the optional ``dask`` extra
  (``pip install 'dpib_taichi[dask]'``) and a file system that the workers and this
  machine share at the same absolute paths (the scene and ``--out`` are passed as absolute
  paths). There each point uses all the cores of its worker's machine unless ``--threads``
  is given (give ``cores / worker threads`` when a worker runs several points at once).
  Nothing of Dask is imported on the local path.
- **Summary.** After the points, ``DIR/summary.csv`` has one row per point, sorted by the
  point index (column ``point``): the swept keys (their values as TOML text), ``folder``,
  ``status`` (the run file's, or ``failed: exit code N ...`` when the process died
  without recording one, ``missing`` when there is no run file), ``steps``, ``sim_time``
  (s), ``wall_seconds`` and ``compile_seconds`` (s, from the run file), from ``/series``
  ``final_kinetic_energy`` (J, last row) and ``max_overlap`` (largest over the record,
  fraction of the smaller diameter), and, when the run file has an ``/intruder`` group,
  the intruder analysis of :func:`dpib_taichi.analysis.kinematics.summary` (``v0``,
  ``t_stop``, ``final_depth``, ... in SI units; ``analysis_error`` when it cannot be
  computed). The table is built from the run files alone, so it is the same whether the
  points ran here or on a cluster, apart from :data:`TIMING_COLUMNS`. The sweep figures
  (:func:`dpib_taichi.analysis.plots.plot_sweep`) of the runs with an intruder go to
  ``DIR/plots``; with none, a note says so and no figure is drawn.
- **Exit code.** 0 when every point is finished, 2 bad input (nothing run), 3 when any
  point is not finished at the end (each such point is reported; the others still ran),
  130 interrupted by Ctrl-C, 143 stopped by SIGTERM (the running points get the same signal,
  write their checkpoint, and resume next time).

Sweep spec file (TOML; ``scenes/paper/sweep.toml`` is one). Recognised by its top-level
``scene`` key, which a scene file never has::

    scene = "impact.toml"                # the scene, relative to this file
    [set]                                # optional: overrides for every point (as --set)
    "time.end" = 0.3
    [param]                              # the swept keys, each a list of values
    "intruder.velocity" = [0.0, 0.18]    # m/s straight down (a number v is [0, 0, -v])

Dotted keys may also be written as sub-tables (``[param.contact] e_n = [0.5, 0.9]``).
On the command line ``--param`` replaces the file's list for the same key or adds a key,
and ``--set`` adds to (and for the same key overrides) the file's ``[set]``.
"""
from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from .errors import OutputError, SceneError, Terminated, UsageError
from .output.lock import FolderLock

# Columns of summary.csv that measure the machine, not the physics: leave them out when
# comparing two sweeps (e.g. the same sweep run locally and on a cluster).
TIMING_COLUMNS = ("wall_seconds", "compile_seconds")

EXIT_OK, EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 2, 3, 130, 143
SPEC_KEYS = ("scene", "set", "param")
LOG_NAME = "sweep.log"
MAX_FOLDER_CHARS = 96


# ----------------------------------------------------------------------------- spec and points


@dataclass
class SweepSpec:
    """What to sweep: the scene file, the swept keys with their values, fixed overrides.

    scene: path of the scene file; params: [(dotted key, [values...]), ...] in grid order;
    sets: ["key=value", ...] applied to every point before its swept values;
    source: the sweep spec file it came from (None for ``dpib sweep SCENE --param``).
    """
    scene: str
    params: list = field(default_factory=list)
    sets: list = field(default_factory=list)
    source: str | None = None


@dataclass
class Point:
    """One point of the sweep: index (grid order), its swept (key, value) pairs, the full
    ``--set`` list of its run, and its folder name under the sweep folder."""
    index: int
    values: tuple
    overrides: list
    folder: str

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={toml_value(v)}" for k, v in self.values)


def toml_value(v) -> str:
    """A value in TOML syntax, as ``--set`` takes it (``0.5``, ``[0.0, 0.0, -0.18]``, ``"mgpcg"``)."""
    from .scene import toml_text
    return toml_text.value(v)


def _flatten(d: dict, prefix: str = "") -> list:
    """Nested tables -> [(dotted key, leaf value), ...] in file order."""
    out = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out += _flatten(v, key)
        else:
            out.append((key, v))
    return out


def _check_key(key: str, what: str):
    if not key or any(not part.strip() for part in key.split(".")):
        raise UsageError(f"{what}: the key {key!r} is not a dotted key path (e.g. contact.k_n)")


def _check_values(key: str, values, what: str) -> list:
    if not isinstance(values, list) or not values:
        raise UsageError(f"{what}: {key} needs a non-empty TOML list of values, e.g. "
                         f"{key}=[0.5, 0.9] (got {toml_value(values) if values is not None else 'nothing'})")
    seen = set()
    for v in values:
        if isinstance(v, dict):
            raise UsageError(f"{what}: {key} = {values!r}: a value is a table; give plain values")
        text = toml_value(v)
        if text in seen:
            raise UsageError(f"{what}: {key}: the value {text} is listed twice")
        seen.add(text)
    return list(values)


def parse_param(item: str) -> tuple:
    """``'KEY=[V1, V2]'`` (TOML list) -> (KEY, [V1, V2]); UsageError naming the item otherwise."""
    from .scene import toml_text
    if "=" not in item:
        raise UsageError(f"--param {item!r}: expected KEY=[V1, V2, ...], e.g. contact.e_n=[0.5,0.9]")
    key, raw = (s.strip() for s in item.split("=", 1))
    _check_key(key, f"--param {item!r}")
    try:
        values = toml_text.loads(f"v = {raw}")["v"]
    except toml_text.TOMLDecodeError as exc:
        raise UsageError(f"--param {item!r}: the values {raw!r} are not a TOML list "
                         f"(e.g. {key}=[0.5, 0.9]; strings in quotes): {exc}") from None
    return key, _check_values(key, values, f"--param {item!r}")


def read_spec(path: str) -> SweepSpec | None:
    """The sweep spec in ``path``, or None when ``path`` is a scene file (no ``scene`` key).

    Raises SceneError when the file is missing and UsageError for a malformed spec.
    """
    from .scene import toml_text
    if not os.path.isfile(path):
        raise SceneError([f"{path}: no such scene or sweep file"], path)
    try:
        with open(path, "rb") as fh:
            data = toml_text.loads(fh.read().decode("utf-8"))
    except (OSError, UnicodeDecodeError, toml_text.TOMLDecodeError):
        return None  # let load_scene report it as the scene error it is
    if "scene" not in data:
        return None
    bad = [k for k in data if k not in SPEC_KEYS]
    if bad:
        raise UsageError(f"{path}: unknown key(s) {', '.join(bad)} in a sweep file "
                         f"(allowed: {', '.join(SPEC_KEYS)})")
    if not isinstance(data["scene"], str) or not data["scene"]:
        raise UsageError(f"{path}: scene = {data['scene']!r}: must be the path of a scene file")
    for k in ("set", "param"):
        if k in data and not isinstance(data[k], dict):
            raise UsageError(f"{path}: {k} must be a table ([{k}]), got {data[k]!r}")
    scene = data["scene"]
    if not os.path.isabs(scene):
        scene = os.path.join(os.path.dirname(os.path.abspath(path)), scene)
    if not os.path.isfile(scene):
        raise SceneError([f"scene = {data['scene']!r}: no such scene file ({scene})"], path)
    params = []
    for key, values in _flatten(data.get("param", {})):
        _check_key(key, f"{path}: [param]")
        params.append((key, _check_values(key, values, f"{path}: [param]")))
    sets = [f"{k}={toml_value(v)}" for k, v in _flatten(data.get("set", {}))]
    return SweepSpec(scene=scene, params=params, sets=sets, source=path)


def build_spec(target: str, params=(), sets=()) -> SweepSpec:
    """The spec of ``dpib sweep TARGET --param ... --set ...``: TARGET is a sweep file or a
    scene file; command-line params replace the file's for the same key, or add keys."""
    spec = read_spec(target) or SweepSpec(scene=target)
    given = set()
    for item in params:
        key, values = parse_param(item)
        if key in given:
            raise UsageError(f"--param {key}: given twice")
        given.add(key)
        for i, (k, _) in enumerate(spec.params):
            if k == key:
                spec.params[i] = (key, values)
                break
        else:
            spec.params.append((key, values))
    spec.sets = list(spec.sets) + list(sets)
    if not spec.params:
        where = f"{target} has no [param] table and " if spec.source else ""
        raise UsageError(f"{where}no --param given: nothing to sweep "
                         "(e.g. --param intruder.velocity=[0.5,1.0])")
    swept = {k for k, _ in spec.params}
    for item in spec.sets:
        key = item.split("=", 1)[0].strip()
        if key in swept:
            raise UsageError(f"--set {item!r}: {key} is also swept (--param); give it one way")
    return spec


def _sanitise(text: str) -> str:
    text = re.sub(r"[\[\]\"' ]", "", text)
    text = re.sub(r"[^A-Za-z0-9._+=-]", "_", text.replace(",", "_"))
    return re.sub(r"_+", "_", text).strip("_") or "_"


def folder_names(params: list, combos: list) -> list:
    """Stable, readable, unique folder names of the grid points (see the module docstring)."""
    keys = [k for k, _ in params]
    lasts = [k.split(".")[-1] for k in keys]
    short = [last if lasts.count(last) == 1 else k for k, last in zip(keys, lasts)]
    names, used = [], set()
    for combo in combos:
        parts = []
        for s, v in zip(short, combo):
            text = v if isinstance(v, str) else toml_value(v)
            parts.append(f"{s}={_sanitise(text)}")
        name = "__".join(parts)
        if len(name) > MAX_FOLDER_CHARS:
            import hashlib
            digest = hashlib.sha1(name.encode()).hexdigest()[:8]
            name = name[:MAX_FOLDER_CHARS - 9] + "~" + digest
        base, n = name, 2
        while name in used:
            name, n = f"{base}_{n}", n + 1
        used.add(name)
        names.append(name)
    return names


def make_points(spec: SweepSpec) -> list:
    """The grid of ``spec``: the cartesian product of its values, first key slowest."""
    combos = list(itertools.product(*[values for _, values in spec.params]))
    names = folder_names(spec.params, combos)
    points = []
    for i, (combo, name) in enumerate(zip(combos, names)):
        values = tuple((k, v) for (k, _), v in zip(spec.params, combo))
        overrides = list(spec.sets) + [f"{k}={toml_value(v)}" for k, v in values]
        points.append(Point(index=i, values=values, overrides=overrides, folder=name))
    return points


def validate_points(spec: SweepSpec, points: list, limits: bool = True) -> list:
    """Load (``place=False``) and validate every point's scene; returns the Scenes.

    limits: the memory estimates must fit this machine (False for points that run on a Dask
    cluster: there each point's ``dpib run`` checks its own machine).

    Raises one SceneError listing every problem; a problem that every point shares (a bad
    key, a bad ``--set``) is listed once, one that only some points have names them.
    """
    from .scene.load import load_scene
    scenes, found = [], {}
    for p in points:
        try:
            scenes.append(load_scene(spec.scene, p.overrides, place=False, limits=limits))
        except SceneError as exc:
            scenes.append(None)
            for prob in exc.problems:
                found.setdefault(prob, []).append(p)
    if found:
        problems = []
        for prob, where in found.items():
            if len(where) == len(points) and len(points) > 1:
                problems.append(prob)
            else:
                problems.append(f"{prob} (point {'; point '.join(f'{q.index}: {q.label}' for q in where)})")
        raise SceneError(problems, spec.source or spec.scene)
    return scenes


# ----------------------------------------------------------------------------- planning


def _flat_scene(data: dict) -> dict:
    return dict(_flatten(data))


def plan_point(scene, run_path: str, force: bool) -> tuple:
    """What to do with one point: ("run" | "skip" | "resume" | "force", note, problem or None).

    scene: the point's validated Scene; run_path its ``run.h5``. See the module docstring.
    """
    if not os.path.exists(run_path):
        return "run", "", None
    if os.path.isdir(run_path):
        return "run", "", f"{run_path} is a folder, not a run file; remove it"
    if force:
        return "force", "--force: rerun from the start", None
    import h5py

    from .scene import schema, toml_text
    try:
        with h5py.File(run_path, "r") as f:
            status = _text(f.attrs.get("status", "running"))
            stored = _text(f.attrs.get("scene", ""))
            has_ckpt = f.get("checkpoint") is not None  # (a link to checkpoint.h5 that resolves)
    except OSError as exc:
        return "force", f"unreadable run file ({exc}): rerun from the start", None
    try:
        old, _ = schema.validate(toml_text.loads(stored))
    except Exception:  # noqa: BLE001 - any unreadable stored scene counts as different
        old = {}
    now, _ = schema.validate(toml_text.loads(scene.text))  # both sides through the same function
    a, b = _flat_scene(old), _flat_scene(now)
    end_key = "time.end"
    differ = sorted(k for k in set(a) | set(b) if k != end_key and a.get(k) != b.get(k))
    if differ:
        shown = ", ".join(f"{k} ({a.get(k)!r} there, {b.get(k)!r} now)" for k in differ[:4])
        more = f" and {len(differ) - 4} more" if len(differ) > 4 else ""
        return "skip", "", (f"{run_path} was run with another scene: {shown}{more}; use --force to "
                            "rerun every point, or another --out")
    if status == "finished" and a.get(end_key) == b.get(end_key):
        return "skip", "finished", None
    if status.startswith("failed"):
        return "force", f"was {status.splitlines()[0][:120]}: rerun from the start", None
    if not has_ckpt:
        return "force", f"{status}, no checkpoint: rerun from the start", None
    if status == "finished":
        return "resume", f"finished at time.end = {a.get(end_key)} s: resume to {b.get(end_key)} s", None
    return "resume", f"{status}: resume from its checkpoint", None


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return str(v)


# ----------------------------------------------------------------------------- running


_live_lock = threading.Lock()
_live: set = set()  # subprocesses of run_point in this process (for Ctrl-C)


def point_command(task: dict) -> list:
    """The ``dpib run`` command line of one task (see :func:`run_point`)."""
    cmd = [sys.executable, "-m", "dpib_taichi", "run", task["scene"], "--out", task["folder"]]
    for o in task["overrides"]:
        cmd += ["--set", o]
    cmd += ["--arch", task.get("arch", "cpu"), "--quiet"]
    if task.get("threads"):
        cmd += ["--threads", str(int(task["threads"]))]
    if task["action"] == "resume":
        cmd.append("--resume")
    elif task["action"] == "force":
        cmd.append("--force")
    return cmd


def run_point(task: dict) -> dict:
    """Run one sweep point as ``python -m dpib_taichi run ...`` in a subprocess; wait for it.

    task: index, scene (absolute path), folder (absolute), overrides (["key=value", ...]),
    action ("run" | "resume" | "force"), arch, threads (None: all cores), cwd (the sweep's
    working folder, so that relative paths in the scene, e.g. ``particles.from``, mean the
    same on a Dask worker; ignored where it does not exist). The subprocess's
    stdout and stderr are appended to ``folder/sweep.log``. Returns dict(index, returncode
    (-1 when it could not start), seconds (wall time of the subprocess, s), message (the
    last line of its output when it failed)). Top-level and plain-data in and out, so a
    thread here or a Dask worker elsewhere can run it.
    """
    try:
        return _run_point(task)
    except OSError as exc:  # the point's folder or its sweep.log cannot be written (a full disk)
        return dict(index=task["index"], returncode=-1, seconds=0.0,
                    message=f"cannot write {exc.filename or task['folder']}: {(exc.strerror or str(exc)).lower()}")


def _run_point(task: dict) -> dict:
    os.makedirs(task["folder"], exist_ok=True)
    log_path = os.path.join(task["folder"], LOG_NAME)
    cmd = point_command(task)
    t0 = time.perf_counter()
    with open(log_path, "a") as log:
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {task['action']}: "
                  + " ".join(_shell_quote(c) for c in cmd) + "\n")
        log.flush()
        try:
            cwd = task.get("cwd")
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    cwd=cwd if cwd and os.path.isdir(cwd) else None)
        except OSError as exc:
            log.write(f"# could not start: {exc}\n")
            return dict(index=task["index"], returncode=-1, seconds=0.0, message=f"could not start: {exc}")
        with _live_lock:
            _live.add(proc)
        try:
            rc = proc.wait()
        finally:
            with _live_lock:
                _live.discard(proc)
        log.write(f"# exit code {rc}\n")
    seconds = time.perf_counter() - t0
    message = ""
    if rc != 0:
        message = _last_line(log_path)
    return dict(index=task["index"], returncode=rc, seconds=seconds, message=message)


def _shell_quote(s: str) -> str:
    import shlex
    return shlex.quote(s)


def _last_line(path: str) -> str:
    try:
        with open(path, errors="replace") as fh:
            lines = [ln.strip() for ln in fh.read().splitlines()[-40:]]
    except OSError:
        return ""
    lines = [ln for ln in lines if ln and not ln.startswith("# ") and not ln.startswith("[Taichi]")]
    return lines[-1][:300] if lines else ""


def _interrupt_live(signum: int = signal.SIGINT):
    """Send ``signum`` (SIGINT or SIGTERM) to the running points: each stops at its next safe
    point with a checkpoint (exit 130 or 143) and resumes when the sweep is run again."""
    with _live_lock:
        procs = list(_live)
    for p in procs:
        try:
            p.send_signal(signum)
        except OSError:
            pass


def run_local(tasks: list, jobs: int, report) -> dict:
    """Run tasks with ``jobs`` at a time on this machine; returns {index: result}.

    On Ctrl-C the running points get SIGINT (they checkpoint and exit 130), on SIGTERM
    (errors.Terminated) SIGTERM (exit 143); the queued ones are dropped, and the exception is
    raised again once they have exited.
    """
    from concurrent.futures import ThreadPoolExecutor, as_completed
    results = {}
    pool = ThreadPoolExecutor(max_workers=max(1, jobs), thread_name_prefix="dpib-sweep")
    try:
        futures = {pool.submit(run_point, t): t for t in tasks}
        for fut in as_completed(futures):
            res = fut.result()
            results[res["index"]] = res
            report(res)
    except KeyboardInterrupt as exc:
        pool.shutdown(wait=False, cancel_futures=True)
        _interrupt_live(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
        pool.shutdown(wait=True)
        raise
    pool.shutdown(wait=True)
    return results


def connect_dask(address: str):
    """A ``distributed.Client`` on the scheduler at ``address``; UsageError (exit 2) when
    dask.distributed is not installed (the optional ``dask`` extra) or nothing answers."""
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed, which is not installed; install the "
                         "'dask' extra: pip install 'dpib_taichi[dask]' (or run without --scheduler, "
                         "with --jobs N on this machine)") from None
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"--scheduler {address}: cannot connect to a Dask scheduler there ({exc})") from None


def run_dask(tasks: list, client, report) -> dict:
    """Submit the tasks through ``client`` (:func:`connect_dask`); returns {index: result}.

    Each task is one :func:`run_point` call on a worker (``pure=False``: never cached).
    A task that raises on the worker (e.g. it lost its worker) counts as failed. Closes
    the client at the end.
    """
    from distributed import as_completed
    results = {}
    futures = []
    try:
        keys = [f"dpib-sweep-point-{t['index']}-{os.getpid()}-{time.time_ns()}" for t in tasks]
        futures = client.map(run_point, tasks, key=keys, pure=False)
        index_of = {f.key: t["index"] for f, t in zip(futures, tasks)}
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker's error, reported as a failed point
                res = dict(index=index_of[fut.key], returncode=-1, seconds=0.0,
                           message=f"the Dask task failed: {type(exc).__name__}: {exc}")
            results[res["index"]] = res
            report(res)
    except KeyboardInterrupt:
        client.cancel(futures)
        raise
    finally:
        client.close()
    return results


# ----------------------------------------------------------------------------- summary


def _series_columns(f) -> dict:
    import numpy as np
    out = {}
    g = f.get("series")
    if g is None:
        return out
    if "kinetic_energy" in g and g["kinetic_energy"].shape[0]:
        out["final_kinetic_energy"] = float(np.asarray(g["kinetic_energy"])[-1])
    if "max_overlap" in g and g["max_overlap"].shape[0]:
        out["max_overlap"] = float(np.max(np.asarray(g["max_overlap"])))
    return out


def summary_row(point: Point, folder: str, result: dict | None = None) -> tuple:
    """(row dict, Kinematics or None) of one point from its run file (see the module docstring).

    folder: the point's folder (absolute or relative); result: this invocation's
    :func:`run_point` result, if it ran (only used when the run file records no outcome).
    """
    import h5py
    row = {"point": point.index}
    for k, v in point.values:
        row[k] = v if isinstance(v, str) else toml_value(v)
    row["folder"] = point.folder
    path = os.path.join(folder, "run.h5")
    kin = None
    status = "missing"
    info = {}
    has_intruder = False
    if os.path.isfile(path):
        try:
            with h5py.File(path, "r") as f:
                status = _text(f.attrs.get("status", "running"))
                info["steps"] = int(f.attrs.get("steps", 0))
                info["sim_time"] = float(f.attrs.get("sim_time", float("nan")))
                for k in TIMING_COLUMNS:
                    info[k] = float(f.attrs.get(k, float("nan")))
                info.update(_series_columns(f))
                has_intruder = "intruder" in f
        except OSError as exc:
            status = f"unreadable run file ({exc})"
    rc = (result or {}).get("returncode", 0)
    if rc != 0 and status in ("running", "missing"):
        status = f"failed: exit code {rc} (see {point.folder}/{LOG_NAME})"
    row["status"] = status.splitlines()[0] if status else status
    for k in ("steps", "sim_time", *TIMING_COLUMNS, "final_kinetic_energy", "max_overlap"):
        row[k] = info.get(k, "")
    if has_intruder:
        from .analysis.kinematics import analyse_run
        try:
            kin, s = analyse_run(path)
            row.update(s)
            row["analysis_error"] = ""
        except (KeyError, ValueError, OSError) as exc:
            row["analysis_error"] = str(exc).splitlines()[0]
    return row, kin


def write_outputs(points: list, out_dir: str, results: dict | None = None, log=print) -> tuple:
    """summary.csv and the sweep plots of a sweep folder; returns (rows, csv path, plot paths).

    Rows are in point-index order; the plots cover the points whose run has an intruder
    and whose analysis succeeded (none: a note, no plots).
    """
    from .analysis.kinematics import write_summary_csv
    results = results or {}
    rows, kins = [], []
    for p in sorted(points, key=lambda q: q.index):
        row, k = summary_row(p, os.path.join(out_dir, p.folder), results.get(p.index))
        rows.append(row)
        if k is not None:
            kins.append(k)
    csv_path = write_summary_csv(rows, os.path.join(out_dir, "summary.csv"))
    plots = []
    if kins:
        from .analysis.plots import plot_sweep
        try:
            plots = plot_sweep(kins, os.path.join(out_dir, "plots"))
        except Exception as exc:  # noqa: BLE001 - figures are a by-product; the runs and table stand
            print(f"note: the sweep plots failed ({type(exc).__name__}: {exc}); summary.csv is written",
                  file=sys.stderr)
    else:
        log("note: no point's run has an /intruder record (DEM-only runs): no sweep plots; "
            "the summary has their /series columns")
    return rows, csv_path, plots


# ----------------------------------------------------------------------------- the verb


def sweep(target: str, params=(), sets=(), out: str | None = None, jobs: int = 1,
          scheduler: str | None = None, arch: str = "cpu", threads: int | None = None,
          force: bool = False, quiet: bool = False) -> int:
    """``dpib sweep``: validate, plan, run the points, write summary.csv and plots.

    Returns the exit code (module docstring); raises SceneError / UsageError for bad input
    before anything runs, OutputError (exit 3) when the summary or its figures cannot be written.
    """
    log = (lambda *a, **k: None) if quiet else print
    if jobs < 1:
        raise UsageError(f"--jobs {jobs}: must be at least 1")
    if threads is not None and threads < 1:
        raise UsageError(f"--threads {threads}: must be at least 1")
    spec = build_spec(target, params, sets)
    points = make_points(spec)
    scenes = validate_points(spec, points, limits=scheduler is None)
    out_dir = out or os.path.join("runs", f"{scenes[0].name}_sweep")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise UsageError(f"--out {out_dir}: exists and is not a folder")
    from .runner import make_output_folder
    make_output_folder(out_dir)  # creatable and writable, before anything runs
    lock = FolderLock(out_dir, what="sweep")  # one sweep per folder (each point's run locks its own)
    try:
        return _run_sweep(spec, points, scenes, out_dir, jobs, scheduler, arch, threads, force, log)
    finally:
        lock.release()


def _run_sweep(spec, points, scenes, out_dir, jobs, scheduler, arch, threads, force, log) -> int:
    """sweep()'s work once its folder is checked and locked: plan, run, summarise."""
    plans, problems = [], []
    for p, sc in zip(points, scenes):
        action, note, problem = plan_point(sc, os.path.join(out_dir, p.folder, "run.h5"), force)
        plans.append((action, note))
        if problem:
            problems.append(problem)
    if problems:
        raise UsageError("the sweep folder holds runs that do not match this sweep:\n"
                         + "\n".join(f"  - {q}" for q in problems))
    client = connect_dask(scheduler) if scheduler else None
    os.makedirs(out_dir, exist_ok=True)
    if threads is None and scheduler is None and jobs > 1:
        threads = max(1, (os.cpu_count() or 1) // jobs)
    scene_abs = os.path.abspath(spec.scene)
    n = len(points)
    tasks = [dict(index=p.index, scene=scene_abs, folder=os.path.abspath(os.path.join(out_dir, p.folder)),
                  overrides=list(p.overrides), action=action, arch=arch, threads=threads, cwd=os.getcwd())
             for p, (action, _) in zip(points, plans) if action != "skip"]
    n_resume = sum(1 for t in tasks if t["action"] == "resume")
    where = f"on the Dask scheduler {scheduler}" if scheduler else f"{jobs} at a time"
    log(f"sweep: {n} point(s) of {spec.scene} -> {out_dir}: "
        + (f"{len(tasks)} to run {where}" if tasks else "nothing to run")
        + (f" ({n_resume} resumed)" if n_resume else "") + f", {n - len(tasks)} finished and skipped")
    for p, (action, note) in zip(points, plans):
        if action == "skip":
            log(f"[{p.index + 1}/{n}] {p.label}: {note}, skipped")
        elif note:
            log(f"[{p.index + 1}/{n}] {p.label}: {note}")
    by_index = {p.index: p for p in points}

    def report(res):
        p = by_index[res["index"]]
        if res["returncode"] == 0:
            log(f"[{p.index + 1}/{n}] {p.label}: finished ({res['seconds']:.1f} s) -> "
                f"{os.path.join(out_dir, p.folder)}")
        else:
            log(f"[{p.index + 1}/{n}] {p.label}: FAILED (exit code {res['returncode']}): {res['message']} "
                f"(log: {os.path.join(out_dir, p.folder, LOG_NAME)})")

    interrupted = 0  # the exit code of a stop by a signal
    results = {}
    try:
        if client is not None:
            results = run_dask(tasks, client, report)
        elif tasks:
            results = run_local(tasks, jobs, report)
    except KeyboardInterrupt as exc:
        interrupted = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        log(f"\nsweep {'terminated (SIGTERM)' if isinstance(exc, Terminated) else 'interrupted'}: running "
            "points wrote their checkpoints; run the same command to resume")
    try:
        rows, csv_path, plots = write_outputs(points, out_dir, results, log=log)
    except OSError as exc:
        raise OutputError(f"{(exc.strerror or str(exc)).lower()} writing the sweep's summary or plots "
                          f"({exc.filename or out_dir}); the points' run files are as their runs left them") from None
    log(f"wrote {csv_path}")
    for q in plots:
        log(f"wrote {q}")
    bad = [r for r in rows if r["status"] != "finished"]
    if interrupted:
        return interrupted
    if bad:
        print(f"sweep: {len(bad)} of {n} point(s) not finished: "
              + "; ".join(f"{r['point']} ({r['folder']}): {r['status']}" for r in bad), file=sys.stderr)
        return EXIT_FAILED
    log(f"sweep: all {n} point(s) finished")
    return EXIT_OK
