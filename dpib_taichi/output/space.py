"""Disk space of a run's output: the estimate of what a run writes, the free space of a folder,
and the refusal of a run whose output cannot fit.

Estimate (bytes), from the scene's schedules (scene.derived) and its sizes, of the run folder
(output/runfile.py: run.h5, snapshots/NNNNNN.h5, checkpoint.h5):

    snapshots  = snapshots * ((4 n + 5 c_gas) r + 6 n l + H)
                                                          (one file each: position and radius (real),
                                                           velocity and angular velocity (low) per
                                                           bead; voidage, pressure and the 3 velocity
                                                           components per gas cell; H =
                                                           SNAPSHOT_HEADERS, the HDF5 superblock and
                                                           object headers of a snapshot file)
    run.h5     = ceil(rows / C) C * 48 * 8                (/series and /intruder: at most 48 columns
                                                           of 8 bytes a row, in chunks of C =
                                                           SERIES_CHUNK rows)
               + FILE_HEADERS + snapshots * LINK_BYTES    (root attributes: the scene and the derived
                                                           quantities; the series' object headers; a
                                                           link per snapshot)
    checkpoint = n (5 r + (36 + 3 S + 3 g + 3 i) l)       (x radius mass (real); v w f t vp wp,
                 + n (8 + 4 S)                             wall_dt (6 walls), hist_dt (S slots), f_ext
                                                           (g = 1 with gas), int_dt (i = 1 with an
                                                           intruder) (low); pid, hist_n, hist_pid)
               + 6 c_gas r + CHECKPOINT_HEADERS           (its gas fields; its file's headers)
    run folder = snapshots + run.h5 + checkpoint
    peak       = run folder + checkpoint + run.h5         (a flush writes a new checkpoint and a copy of
                                                           run.h5 beside the old ones, then renames)
    frames     = frames * W H 3                           (PNG frames, at most their raw RGB size)
    video      = frames / 10                              (the MP4 of the frames)

with n beads, c_gas gas cells, r and l the bytes of a "real" and a "low" field
(physics/layout.py: 8 and 8 for f64, 8 and 4 for mixed, 4 and 4 for f32), S the history
slots, snapshots = floor(S_end / s_snap) + 1 + (1 when the end is off the schedule) and rows
alike. The free space is statvfs's f_bavail * f_frsize (what an unprivileged process may use).
"""
from __future__ import annotations

import os
import re

from ..errors import UsageError

MiB = 2 ** 20
SNAPSHOT_HEADERS = 12 * 1024  # bytes of HDF5 metadata of one snapshot file (2-3 groups, 4-9 datasets)
FILE_HEADERS = 64 * 1024  # bytes of run.h5's root attributes and the series' object headers
LINK_BYTES = 256  # bytes of run.h5 per snapshot link (the link message and its share of the group)
CHECKPOINT_HEADERS = 32 * 1024  # bytes of the checkpoint file's superblock and object headers (<= 50 datasets)
SERIES_CHUNK = 256  # rows per chunk of a series dataset (output/runfile.py writes them so)


SNAPSHOTS = "snapshots"  # the folder of the snapshot files, beside run.h5
CHECKPOINT = "checkpoint.h5"  # the checkpoint file, beside run.h5
SNAPSHOT_FILE = re.compile(r"^\d{6,}\.h5(\.tmp)?$")  # a snapshot file's name, or its temporary's


def run_folder_files(path: str) -> list[str]:
    """The files of the run whose run file is ``path`` that exist, as the writer (output/runfile.py)
    names them: run.h5, checkpoint.h5, snapshots/NNNNNN.h5 and their temporaries (run.h5 first)."""
    folder = os.path.dirname(os.path.abspath(path))
    names = [path, path + ".tmp", os.path.join(folder, CHECKPOINT), os.path.join(folder, CHECKPOINT + ".tmp")]
    sdir = os.path.join(folder, SNAPSHOTS)
    if os.path.isdir(sdir):
        names += [os.path.join(sdir, n) for n in sorted(os.listdir(sdir)) if SNAPSHOT_FILE.match(n)]
    return [n for n in names if os.path.isfile(n)]


def run_folder_bytes(path: str) -> int:
    """Bytes of the run's files (:func:`run_folder_files`)."""
    total = 0
    for n in run_folder_files(path):
        try:
            total += os.path.getsize(n)
        except OSError:
            pass
    return total


def _scheduled(end_steps: int, every: int) -> int:
    """Outputs of a schedule over end_steps steps: step 0, each multiple, and an off-schedule end."""
    return end_steps // every + 1 + (1 if end_steps % every else 0)


def output_bytes(scene) -> dict:
    """{'snapshots', 'run_h5', 'checkpoint', 'run_file' (the run folder), 'peak', 'frames', 'total'}:
    the estimate of the module docstring (bytes); total = peak + frames (with the video)."""
    d, dd = scene.data, scene.derived
    n = int(dd["n_beads"])
    from ..physics.layout import role_bytes
    sizes = role_bytes(d["time"]["precision"])
    r, lo = sizes["real"], sizes["low"]
    S = int(d["contact"]["slots"])
    cells = 1
    if "fluid" in d:
        for c in d["fluid"]["cells"]:
            cells *= int(c)
    else:
        cells = 0
    end = int(dd["end_steps"])
    snaps = _scheduled(end, int(dd["snapshot_steps"]))
    rows = _scheduled(end, int(dd["series_steps"]))
    g, i = int("fluid" in d), int("intruder" in d)
    rows = -(-rows // SERIES_CHUNK) * SERIES_CHUNK
    snapshots = snaps * ((4 * n + 5 * cells) * r + 6 * n * lo + SNAPSHOT_HEADERS)
    run_h5 = rows * 48 * 8 + FILE_HEADERS + snaps * LINK_BYTES
    checkpoint = (n * (5 * r + (36 + 3 * S + 3 * g + 3 * i) * lo) + n * (8 + 4 * S) + 6 * cells * r
                  + CHECKPOINT_HEADERS)
    run_file = snapshots + run_h5 + checkpoint
    peak = run_file + checkpoint + run_h5
    frames = 0
    if "render" in d:
        from ..render.live import render_steps
        k = _scheduled(end, render_steps(scene))
        frames = k * d["render"]["width"] * d["render"]["height"] * 3
        frames += frames // 10
    return dict(snapshots=snapshots, run_h5=run_h5, checkpoint=checkpoint, run_file=run_file, peak=peak,
                frames=frames, total=peak + frames)


def free_bytes(folder: str) -> int | None:
    """Bytes free for this process in the file system of ``folder`` (None when it cannot be told)."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    return int(st.f_bavail) * int(st.f_frsize)


def check_room(scene, folder: str, run_path: str):
    """Refuse (UsageError, exit 2) a run whose estimated output exceeds the free space of
    ``folder``; the files of a run that the run continues or replaces (run.h5, its snapshot files,
    its checkpoint) count as room already taken."""
    free = free_bytes(folder)
    if free is None:
        return
    est = output_bytes(scene)
    have = run_folder_bytes(run_path)
    need = est["total"] - have
    if need > free:
        parts = (f"a run folder of about {est['run_file'] / MiB:.4g} MiB, {est['peak'] / MiB:.4g} MiB during a "
                 "flush (a new checkpoint and a copy of run.h5 beside the old ones)")
        if est["frames"]:
            parts += f", frames and video up to {est['frames'] / MiB:.4g} MiB"
        raise UsageError(f"--out {folder}: the run's output needs about {need / MiB:.4g} MiB ({parts}) but "
                         f"the disk has {free / MiB:.4g} MiB free; free space, choose another --out, or "
                         "write less (output.snapshot_interval, time.end, render.interval)")
