"""The run folder (``run.h5``, ``snapshots/``, ``checkpoint.h5``; layout: docs/runfile.md) and
its crash-safe flush protocol.

Layout: ``run.h5`` holds the root attributes (scene, version, taichi_version, arch, steps,
sim_time, wall_seconds, output_seconds, status, derived quantities), ``/series/*`` and
``/intruder/*`` (one row per series interval) and links: ``/snapshots/NNNNNN`` is an HDF5
external link to ``snapshots/NNNNNN.h5`` (root attribute ``time``; ``particles/position`` ...),
``/checkpoint`` one to ``checkpoint.h5`` (the state to resume from). Readers open run.h5 and
read ``f["snapshots/000000/particles/position"]`` or ``f["checkpoint"]`` as if they were inside
it (HDF5 resolves a relative external link against the folder of the file that holds it).

Why several files: a flush then writes only what is new. Each snapshot is written once, to its
own file, and never rewritten; the checkpoint (fixed size) is one file rewritten whole; run.h5,
small (rows and links), is rewritten object by object (so it holds no dead space) and renamed. In-place appends to one HDF5 file
would be cheaper still but are not crash safe (a kill in the middle of a write may leave its
metadata half written), so every file is written under a temporary name, fsynced and renamed
(atomic on POSIX), and a flush makes its files visible in this order:

1. the new snapshot files (``snapshots/NNNNNN.h5``): not yet linked, invisible to readers;
2. ``run.h5`` (its copy with the new rows, links and attributes renamed over it): the commit;
3. ``checkpoint.h5``: never newer than run.h5's rows, so that a resume, which cuts the rows and
   snapshots back to the checkpoint (:func:`truncate_after`), finds every row it keeps. (The
   first flush of a run renames its checkpoint before run.h5: there is no run.h5 yet, and
   run.h5 never links a checkpoint that is not there.)

A run killed at any moment, SIGKILL included, therefore leaves run.h5 as its last flush (or the
one before) left it, every link resolving, and at most orphans: snapshot files no link names
and ``*.tmp`` files, which :func:`remove_orphans` deletes at a resume and the first flush of a
new run deletes with every other file of an earlier run in the folder. run.h5's attribute
``run_id`` (random, set at the run's first flush) is also written into each snapshot file and
the checkpoint file, and :func:`read_checkpoint` refuses a checkpoint of another run.

Write failures (a full disk, a file size limit) are OutputError (exit 3): the flush's new files
are removed and the folder stays as its last complete flush left it. A flush first checks the
free space and the file size limit (cheap: statvfs, getrlimit), then writes all its files under
temporary names in one forked child (:func:`isolated`), so that an HDF5 write error cannot
leave this process's HDF5 in a state that crashes it; the fsyncs and renames are the parent's.
"""
from __future__ import annotations

import os
import re
import resource
import shutil
import signal
import sys
import time
import uuid

import h5py
import numpy as np

from ..errors import OutputError
from .space import CHECKPOINT, SERIES_CHUNK, SNAPSHOTS, free_bytes, run_folder_bytes, run_folder_files

FLUSH_SLACK = 1 << 16  # bytes of HDF5 metadata a file of a flush may add beyond its arrays
WHY = "dpib-write-failed: "  # the line by which the writing child names its failure


def _reason(exc: BaseException) -> str:
    """The cause of a failed write in words: the errno's text (HDF5 reports it inside its
    message as 'errno = N'), else the exception's own text."""
    if isinstance(exc, WriteFailed):
        return str(exc)
    err = getattr(exc, "errno", None)
    if not err:
        m = re.search(r"errno = (\d+)", str(exc))
        err = int(m.group(1)) if m else None
    if err:
        return os.strerror(err).lower()
    return f"{type(exc).__name__}: {exc}"


def isolated(work):
    """Run ``work()`` (HDF5 writes) in a forked child process and wait for it; raise WriteFailed
    with the reason when it fails in any way.

    Why a child: after a failed write (a full disk, a file size limit) HDF5 keeps buffers it
    cannot flush; it then reports errors at every later release of one of its objects and may
    crash in the file's close or at the interpreter's end. In a child the parent's HDF5 never
    sees the failure: the child ends with os._exit (no HDF5 shutdown), its stderr (HDF5's error
    stack) goes to a pipe that the parent reads for the errno, and a crash is only the child's.
    The child ignores SIGINT and SIGTERM (the parent decides when to stop) and is killed when the
    parent dies (:func:`_die_with`)."""
    r, w = os.pipe()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: nothing here may return or raise
        code = 0
        try:
            os.close(r)
            _die_with(parent)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            os.dup2(w, 2)
            work()
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            code = 1
            try:
                os.write(w, f"\n{WHY}{_reason(exc)}\n".encode(errors="replace"))
            except BaseException:  # noqa: BLE001
                pass
        finally:
            os._exit(code)
    os.close(w)
    chunks = []
    while True:
        try:
            b = os.read(r, 65536)
        except InterruptedError:
            continue
        if not b:
            break
        if sum(map(len, chunks)) < 1 << 20:
            chunks.append(b)
    os.close(r)
    _, status = os.waitpid(pid, 0)
    if status == 0:
        return
    text = b"".join(chunks).decode(errors="replace")
    why = [ln[len(WHY):] for ln in text.splitlines() if ln.startswith(WHY)]
    m = re.search(r"errno = (\d+)", text)
    if m:
        raise WriteFailed(os.strerror(int(m.group(1))).lower())
    if why:
        raise WriteFailed(why[-1])
    sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
    raise WriteFailed(f"the writing process died ({signal.Signals(sig).name})" if sig
                      else f"the writing process failed (exit status {os.waitstatus_to_exitcode(status)})")


def _die_with(parent: int):
    """In the writing child: end when the parent ends (Linux: PR_SET_PDEATHSIG), so that a child
    of a killed run cannot go on writing temporary files that a later run of the folder writes too."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent ended before the call
        os._exit(1)


class WriteFailed(OSError):
    """A write of :func:`isolated` failed; its text is the reason."""


def _fsync_dir(path: str):
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)) or ".", os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def write_replacing(path: str, work, after: str, tmp: str | None = None):
    """The file at ``path`` rewritten as one step: ``work()`` writes ``tmp`` (default path +
    ".tmp") in an isolated child, then tmp is fsynced and renamed over path (atomic on POSIX).
    On any failure tmp is removed, path is left as it was, and OutputError says
    "<reason> writing <path><after>"."""
    tmp = tmp or path + ".tmp"
    try:
        isolated(work)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(path)
    except OSError as exc:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise OutputError(f"{_reason(exc)} writing {path}{after}") from None


def _remove(paths):
    for p in paths:
        try:
            os.remove(p)
        except FileNotFoundError:
            pass


def _fsync_file(path: str):
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def _write_snapshot(path: str, time: float, data: dict, run_id: str):
    """One snapshot file: root attributes time and run_id, a group per part (particles, ...)."""
    with h5py.File(path, "w") as f:
        f.attrs["time"] = time
        f.attrs["run_id"] = run_id
        for sub, arrays in data.items():
            sg = f.create_group(sub)
            for k, a in arrays.items():
                sg.create_dataset(k, data=a)


def _write_checkpoint(path: str, checkpoint: dict, run_id: str):
    with h5py.File(path, "w") as f:
        f.attrs["run_id"] = run_id
        for k, v in checkpoint.items():
            f.create_dataset(k, data=np.asarray(v))


def _nbytes(arrays) -> int:
    return int(sum(np.asarray(a).nbytes for a in arrays))


def snapshot_sources(f) -> dict:
    """{name: (file, path inside it)} of the snapshots of a run file open as ``f``: where the data
    lies (the snapshot file of an external link; the run file itself for a snapshot group inside
    it, as in a bed.h5 or a run file of an earlier layout)."""
    out = {}
    if "snapshots" not in f:
        return out
    g = f["snapshots"]
    base = os.path.dirname(os.path.abspath(f.filename))
    for name in g.keys():
        link = g.get(name, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            out[name] = (os.path.normpath(os.path.join(base, link.filename)), link.path)
        else:
            out[name] = (os.path.abspath(f.filename), f"/snapshots/{name}")
    return out


class RunWriter:
    """Buffers output between flushes and writes it with the protocol of the module docstring."""

    def __init__(self, path: str, root_attrs: dict | None = None, create: bool = True):
        self.path = path
        self.folder = os.path.dirname(os.path.abspath(path))
        self.groups: dict[str, dict[str, list]] = {}
        self.snapshots: list[tuple[str, float, dict]] = []
        self.pending_create = None
        if create:
            self.pending_create = dict(root_attrs or {})
            self.pending_create["run_id"] = uuid.uuid4().hex
        # of the run file on disk, read at the first flush of a continued run: run_id, the
        # output_seconds so far, the snapshot names it links
        self.run_id = self.pending_create["run_id"] if create else None
        self.output_seconds = 0.0
        self.linked: set | None = set() if create else None

    def _load(self):
        if self.linked is not None:
            return
        with h5py.File(self.path, "r") as f:
            self.run_id = str(f.attrs.get("run_id", "")) or uuid.uuid4().hex
            self.output_seconds = float(f.attrs.get("output_seconds", 0.0))
            self.linked = set(f["snapshots"].keys()) if "snapshots" in f else set()

    def _create(self, tmp: str):
        """The first flush makes the file: a run.h5 holds a checkpoint from its first flush on, except
        that of a run whose initial state failed a guard (status "failed: ...", snapshot 0 only)."""
        with h5py.File(tmp, "w") as f:
            for k, v in self.pending_create.items():
                f.attrs[k] = v
            f.attrs["status"] = "running"
            f.create_group("series")
            f.create_group("snapshots")

    # ------------------------------------------------------------ buffering
    def add_row(self, group: str, row: dict):
        """One row of a time-series group (``series``, ``intruder``, ...)."""
        buf = self.groups.setdefault(group, {})
        for k, v in row.items():
            buf.setdefault(k, []).append(np.asarray(v))

    def add_snapshot(self, index: int, time: float, data: dict):
        """data: {"particles": {"position": array, ...}, "fluid": {...}}."""
        self.snapshots.append((f"{index:06d}", float(time), data))

    # ------------------------------------------------------------ flushing
    def pending_bytes(self, checkpoint: dict | None = None) -> int:
        """Bytes of the buffered rows and snapshots and of ``checkpoint`` (their arrays' nbytes)."""
        total = self._row_bytes()
        total += sum(self._snapshot_bytes(data) for _, _, data in self.snapshots)
        return total + _nbytes((checkpoint or {}).values())

    def _row_bytes(self) -> int:
        return _nbytes(v for cols in self.groups.values() for rows in cols.values() for v in rows)

    @staticmethod
    def _snapshot_bytes(data: dict) -> int:
        return _nbytes(a for arrays in data.values() for a in arrays.values())

    def flush(self, checkpoint: dict | None = None, attrs: dict | None = None):
        """Write the buffered output (and ``checkpoint``, ``attrs``): new snapshot files, run.h5 by copy
        and rename, the checkpoint file (module docstring).

        Before it: the free space of the folder must hold the flush's new files (the snapshots, a
        second checkpoint beside the old one until the rename, a copy of run.h5 with the new rows,
        FLUSH_SLACK of HDF5 metadata each), and the file size limit the largest of them, else
        OutputError without writing anything. Any error while writing (OSError or an HDF5 error: a
        full disk, a file size limit) removes the flush's files and raises OutputError naming the
        reason and the time; the folder stays as the last complete flush left it, and the buffered
        output stays buffered. The first flush of a new run removes the files of an earlier run in
        the folder (run.h5 first) once the checks have passed.
        """
        t0 = time.perf_counter()
        when = f" at t = {float(attrs['sim_time']):.6g} s" if attrs and "sim_time" in attrs else ""
        create = self.pending_create is not None
        self._load()
        ck_path = os.path.join(self.folder, CHECKPOINT)
        sdir = os.path.join(self.folder, SNAPSHOTS)
        sizes = [self._snapshot_bytes(data) + FLUSH_SLACK for _, _, data in self.snapshots]
        ck_size = _nbytes(checkpoint.values()) + FLUSH_SLACK if checkpoint is not None else 0
        run_size = (0 if create else os.path.getsize(self.path)) + self._row_bytes() + FLUSH_SLACK
        need = sum(sizes) + ck_size + run_size
        free = free_bytes(self.folder)
        if free is not None and create:
            free += run_folder_bytes(self.path)  # an earlier run's files, removed first
        if free is not None and need > free:
            raise OutputError(f"no space left on device writing {self.path}{when}: the flush needs about "
                              f"{need / 2**20:.4g} MiB, the disk has {free / 2**20:.4g} MiB free; the run file "
                              "keeps its last complete flush (--resume continues from its checkpoint once "
                              "there is room)")
        largest = max([run_size, ck_size, *sizes])
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if limit != resource.RLIM_INFINITY and largest > limit:
            raise OutputError(f"file too large writing {self.path}{when}: the flush needs a file of about "
                              f"{largest / 2**20:.4g} MiB, beyond this process's file size limit (ulimit -f) of "
                              f"{limit / 2**20:.4g} MiB; the run file keeps its last complete flush")
        after = f"{when}; the run file keeps its last complete flush (--resume continues from its checkpoint)"
        try:
            if create:
                _remove(run_folder_files(self.path))  # an earlier run (--force) or its orphans: run.h5 first
                _fsync_dir(self.path)
            if self.snapshots:
                os.makedirs(sdir, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{_reason(exc)} writing {self.path}{after}") from None
        snaps = [(os.path.join(sdir, f"{name}.h5"), name) for name, _, _ in self.snapshots]
        run_tmp, ck_tmp = self.path + ".tmp", ck_path + ".tmp"
        prior, run_id = self.output_seconds, self.run_id

        def work():
            for (final, _), (_, t, data) in zip(snaps, self.snapshots):
                _write_snapshot(final + ".tmp", t, data, run_id)
            if checkpoint is not None:
                _write_checkpoint(ck_tmp, checkpoint, run_id)
            self._write(run_tmp, checkpoint is not None, attrs, prior + time.perf_counter() - t0)

        renamed, committed = [], False
        try:
            isolated(work)
            for final, name in snaps:
                _fsync_file(final + ".tmp")
                os.replace(final + ".tmp", final)
                if name not in self.linked:
                    renamed.append(final)
            if snaps:
                _fsync_dir(snaps[0][0])
            if checkpoint is not None:
                _fsync_file(ck_tmp)
                if create:  # no run.h5 yet: the checkpoint may come first (run.h5 never links a missing one)
                    os.replace(ck_tmp, ck_path)
                    renamed.append(ck_path)
            _fsync_file(run_tmp)
            os.replace(run_tmp, self.path)  # the commit
            committed = True
            _fsync_dir(self.path)
        except OSError as exc:
            _remove([f + ".tmp" for f, _ in snaps] + [ck_tmp, run_tmp] + ([] if committed else renamed))
            raise OutputError(f"{_reason(exc)} writing {self.path}{after}") from None
        self.pending_create = None
        self.linked.update(name for _, name in snaps)
        self.groups = {}
        self.snapshots = []
        if checkpoint is not None and not create:
            try:
                os.replace(ck_tmp, ck_path)
                _fsync_dir(ck_path)
            except OSError as exc:
                _remove([ck_tmp])
                raise OutputError(f"{_reason(exc)} writing {ck_path}{when}; the run file holds this flush, "
                                  "the checkpoint is the previous one") from None
        self.output_seconds = prior + time.perf_counter() - t0

    def _copy(self, tmp: str):
        """run.h5 rewritten at ``tmp`` object by object (attributes, row groups, links), not byte
        for byte: a byte copy edited in place keeps the space of every attribute and link it
        rewrites (HDF5 does not reuse freed space across opens), so run.h5 would grow by some
        kilobytes a flush beyond its rows. The links stay links (HDF5's object copy does not
        follow external links unless asked to)."""
        with h5py.File(self.path, "r") as old, h5py.File(tmp, "w") as f:
            for k, v in old.attrs.items():
                f.attrs[k] = v
            for name in old.keys():
                link = old.get(name, getlink=True)
                if isinstance(link, h5py.ExternalLink):
                    f[name] = h5py.ExternalLink(link.filename, link.path)
                else:
                    old.copy(old[name], f, name=name)

    def _write(self, tmp: str, with_checkpoint: bool, attrs: dict | None, output_seconds: float):
        """run.h5's copy at ``tmp``: the buffered rows appended, a link per new snapshot, the
        checkpoint's link, the attributes."""
        if self.pending_create is not None:
            self._create(tmp)
        else:
            self._copy(tmp)
        with h5py.File(tmp, "r+") as f:
            for gname, cols in self.groups.items():
                g = f.require_group(gname)
                for k, rows in cols.items():
                    arr = np.stack(rows)
                    if k in g:
                        ds = g[k]
                        n0 = ds.shape[0]
                        ds.resize(n0 + arr.shape[0], axis=0)
                        ds[n0:] = arr
                    else:
                        g.create_dataset(k, data=arr, maxshape=(None,) + arr.shape[1:],
                                         chunks=(SERIES_CHUNK,) + arr.shape[1:])
            snaps = f.require_group("snapshots")
            for name, _, _ in self.snapshots:
                if snaps.get(name, getlink=True) is not None:
                    del snaps[name]
                snaps[name] = h5py.ExternalLink(f"{SNAPSHOTS}/{name}.h5", "/")
            if with_checkpoint and not isinstance(f.get("checkpoint", getlink=True), h5py.ExternalLink):
                if f.get("checkpoint", getlink=True) is not None:  # a checkpoint group of an earlier layout
                    del f["checkpoint"]
                f["checkpoint"] = h5py.ExternalLink(CHECKPOINT, "/")
            for k, v in (attrs or {}).items():
                f.attrs[k] = v
            f.attrs["output_seconds"] = output_seconds
            if "run_id" not in f.attrs:  # a run file of an earlier layout, continued
                f.attrs["run_id"] = self.run_id


def read_checkpoint(path: str) -> tuple[dict, dict]:
    """(checkpoint arrays, root attributes) of a run file; KeyError when it has none (or a
    checkpoint file of another run: their run_id differ)."""
    with h5py.File(path, "r") as f:
        if f.get("checkpoint") is None:
            raise KeyError("the run file holds no checkpoint")
        g = f["checkpoint"]
        rid, crid = f.attrs.get("run_id"), g.attrs.get("run_id")
        if rid is not None and crid is not None and str(rid) != str(crid):
            raise KeyError(f"{CHECKPOINT} belongs to another run (run_id {crid}, the run file's {rid})")
        ck = {k: np.asarray(v) for k, v in g.items()}
        attrs = dict(f.attrs)
    return ck, attrs


def remove_orphans(path: str) -> list[str]:
    """Delete the files of the run folder that run.h5 does not link: snapshot files without a
    link, a checkpoint file without one, and every ``*.tmp`` (what a killed flush may leave).
    Returns the paths removed."""
    with h5py.File(path, "r") as f:
        keep = {os.path.abspath(path)}
        keep.update(src for src, _ in snapshot_sources(f).values())
        link = f.get("checkpoint", getlink=True)
        if isinstance(link, h5py.ExternalLink):
            keep.add(os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(path)), link.filename)))
    gone = [p for p in run_folder_files(path) if os.path.abspath(p) not in keep]
    _remove(gone)
    return gone


def truncate_after(path: str, time: float, step: int | None = None, series_steps: int | None = None,
                   snapshot_steps: int | None = None):
    """Drop series rows and snapshots later than ``time`` (before resuming from a checkpoint), their
    snapshot files after run.h5 no longer links them, and the orphans (:func:`remove_orphans`).

    A run that ended off its schedules wrote a last row and snapshot at its end
    step; when that step is off the schedule, resuming drops them too, so a
    resumed run has exactly the rows of an uninterrupted one.
    """
    with h5py.File(path, "r") as f:
        drop = []
        for name in (f["snapshots"].keys() if "snapshots" in f else ()):
            g = f["snapshots"].get(name)  # None: a link to a missing file, dropped
            late = g is None or g.attrs["time"] > time * (1 + 1e-12)
            off = (step is not None and snapshot_steps and int(name) == step and step % snapshot_steps)
            if late or off:
                drop.append(name)
    tmp = path + ".tmp"
    write_replacing(path, lambda: _truncate(path, tmp, time, step, series_steps, drop),
                    " (cutting it back to its checkpoint for --resume); the run file is as it was", tmp=tmp)
    try:
        remove_orphans(path)
    except OSError as exc:
        raise OutputError(f"{_reason(exc)} removing the files {path} no longer links") from None


def _truncate(path, tmp, time, step, series_steps, drop):
    shutil.copyfile(path, tmp)
    with h5py.File(tmp, "r+") as f:
        for gname in list(f.keys()):
            g = f.get(gname)
            if gname in ("checkpoint", "snapshots") or not isinstance(g, h5py.Group) or "time" not in g:
                continue
            keep = int(np.searchsorted(np.asarray(g["time"]), time * (1 + 1e-12), side="right"))
            if (gname in ("series", "intruder") and step is not None and series_steps and step % series_steps
                    and keep > 0 and "step" in g and int(g["step"][keep - 1]) == step):
                keep -= 1
            for k in g:
                if g[k].shape[0] > keep:
                    g[k].resize(keep, axis=0)
        for name in drop:
            del f["snapshots"][name]
