"""The run file ``run.h5`` (its layout: docs/runfile.md) and its crash-safe flush protocol.

Layout: root attributes (scene, version, taichi_version, arch, steps,
sim_time, wall_seconds, compile_seconds, status, derived quantities),
``/series/*`` (one row per series interval), ``/snapshots/NNNNNN/`` (attribute
``time``; ``particles/position`` ...), ``/checkpoint/`` (full state to resume).

Write failures (a full disk, a file size limit) are OutputError (exit 3): the copy is
removed and ``run.h5`` stays as its last complete flush left it. A flush first checks the free
space and the file size limit (cheap: statvfs, getrlimit), then writes the copy in a forked
child (:func:`isolated`), so that an HDF5 write error cannot leave this process's HDF5 in a
state that crashes it.

Crash safety: between flushes the file is closed and complete. A flush copies
the file, appends the buffered rows and snapshots and rewrites the checkpoint
in the copy, fsyncs it and renames it over ``run.h5`` (atomic on POSIX). A run
killed at any moment, SIGKILL included, therefore leaves the previous complete
file. The cost is one file copy per flush; checkpoints are rewritten in place
(fixed shapes) so the file does not grow with them.
"""
from __future__ import annotations

import os
import re
import resource
import shutil
import signal

import h5py
import numpy as np

from ..errors import OutputError
from .space import SERIES_CHUNK, free_bytes

FLUSH_SLACK = 1 << 16  # bytes of HDF5 metadata a flush may add beyond its arrays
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
    The child ignores SIGINT and SIGTERM (the parent decides when to stop)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: nothing here may return or raise
        code = 0
        try:
            os.close(r)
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


class RunWriter:
    """Buffers output between flushes and writes it with the copy-and-rename protocol."""

    def __init__(self, path: str, root_attrs: dict | None = None, create: bool = True):
        self.path = path
        self.series: dict[str, list] = {}
        self.groups: dict[str, dict[str, list]] = {}
        self.snapshots: list[tuple[str, float, dict]] = []
        self.pending_create = dict(root_attrs or {}) if create else None
        # bytes of the checkpoint this writer last wrote (rewritten in place: a flush grows the file
        # only by what a larger one adds); None: not known, counted in full
        self.checkpoint_bytes = None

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
        total = sum(np.asarray(v).nbytes for cols in self.groups.values() for rows in cols.values() for v in rows)
        total += sum(np.asarray(a).nbytes for _, _, data in self.snapshots for arrays in data.values()
                     for a in arrays.values())
        total += sum(np.asarray(v).nbytes for v in (checkpoint or {}).values())
        return int(total)

    def flush(self, checkpoint: dict | None = None, attrs: dict | None = None):
        """Write the buffered output (and ``checkpoint``, ``attrs``) by copy and rename.

        Before it: the free space of the folder and the file size limit must hold the copy (the
        file's size, the buffered bytes, what the checkpoint adds beyond the one it replaces in place
        and FLUSH_SLACK for HDF5's metadata), else OutputError without writing anything. Any
        error while writing (OSError or an HDF5 error: a full disk, a file size limit) removes the
        copy and raises OutputError naming the reason and the time; run.h5 stays as the last
        complete flush left it, and the buffered output stays buffered.
        """
        when = f" at t = {float(attrs['sim_time']):.6g} s" if attrs and "sim_time" in attrs else ""
        tmp = self.path + ".tmp"
        have = os.path.getsize(self.path) if self.pending_create is None and os.path.exists(self.path) else 0
        ck = self.pending_bytes(checkpoint) - self.pending_bytes()
        grows = ck if self.checkpoint_bytes is None else max(0, ck - self.checkpoint_bytes)
        need = have + self.pending_bytes() + grows + FLUSH_SLACK
        free = free_bytes(os.path.dirname(os.path.abspath(self.path)))
        if free is not None and need > free:
            raise OutputError(f"no space left on device writing {self.path}{when}: the flush needs about "
                              f"{need / 2**20:.4g} MiB, the disk has {free / 2**20:.4g} MiB free; the run file "
                              "keeps its last complete flush (--resume continues from its checkpoint once "
                              "there is room)")
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if limit != resource.RLIM_INFINITY and need > limit:
            raise OutputError(f"file too large writing {self.path}{when}: the flush needs a file of about "
                              f"{need / 2**20:.4g} MiB, beyond this process's file size limit (ulimit -f) of "
                              f"{limit / 2**20:.4g} MiB; the run file keeps its last complete flush")
        write_replacing(self.path, lambda: self._write(tmp, checkpoint, attrs),
                        f"{when}; the run file keeps its last complete flush (--resume continues from "
                        "its checkpoint)", tmp=tmp)
        self.pending_create = None
        if checkpoint is not None:
            self.checkpoint_bytes = ck
        self.groups = {}
        self.snapshots = []

    def _write(self, tmp: str, checkpoint: dict | None, attrs: dict | None):
        if self.pending_create is not None:
            self._create(tmp)
        else:
            shutil.copyfile(self.path, tmp)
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
            for name, t, data in self.snapshots:
                if name in snaps:
                    del snaps[name]
                s = snaps.create_group(name)
                s.attrs["time"] = t
                for sub, arrays in data.items():
                    sg = s.create_group(sub)
                    for k, a in arrays.items():
                        sg.create_dataset(k, data=a)
            if checkpoint is not None:
                g = f.require_group("checkpoint")
                for k, v in checkpoint.items():
                    v = np.asarray(v)
                    if k in g and g[k].shape == v.shape and g[k].dtype == v.dtype:
                        g[k][...] = v
                    else:
                        if k in g:
                            del g[k]
                        g.create_dataset(k, data=v)
            for k, v in (attrs or {}).items():
                f.attrs[k] = v


def read_checkpoint(path: str) -> tuple[dict, dict]:
    """(checkpoint arrays, root attributes) of a run file."""
    with h5py.File(path, "r") as f:
        if "checkpoint" not in f:
            raise KeyError("the run file holds no checkpoint")
        ck = {k: np.asarray(v) for k, v in f["checkpoint"].items()}
        attrs = dict(f.attrs)
    return ck, attrs


def truncate_after(path: str, time: float, step: int | None = None, series_steps: int | None = None,
                   snapshot_steps: int | None = None):
    """Drop series rows and snapshots later than ``time`` (before resuming from a checkpoint).

    A run that ended off its schedules wrote a last row and snapshot at its end
    step; when that step is off the schedule, resuming drops them too, so a
    resumed run has exactly the rows of an uninterrupted one.
    """
    tmp = path + ".tmp"
    write_replacing(path, lambda: _truncate(path, tmp, time, step, series_steps, snapshot_steps),
                    " (cutting it back to its checkpoint for --resume); the run file is as it was", tmp=tmp)


def _truncate(path, tmp, time, step, series_steps, snapshot_steps):
    shutil.copyfile(path, tmp)
    with h5py.File(tmp, "r+") as f:
        for gname in list(f.keys()):
            g = f[gname]
            if gname in ("checkpoint", "snapshots") or not isinstance(g, h5py.Group) or "time" not in g:
                continue
            keep = int(np.searchsorted(np.asarray(g["time"]), time * (1 + 1e-12), side="right"))
            if (gname in ("series", "intruder") and step is not None and series_steps and step % series_steps
                    and keep > 0 and "step" in g and int(g["step"][keep - 1]) == step):
                keep -= 1
            for k in g:
                if g[k].shape[0] > keep:
                    g[k].resize(keep, axis=0)
        if "snapshots" in f:
            for name in list(f["snapshots"].keys()):
                late = f["snapshots"][name].attrs["time"] > time * (1 + 1e-12)
                off = (step is not None and snapshot_steps and int(name) == step and step % snapshot_steps)
                if late or off:
                    del f["snapshots"][name]
