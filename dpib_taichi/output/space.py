"""Disk space of a run's output: the estimate of what a run writes, the free space of a folder,
and the refusal of a run whose output cannot fit.

Estimate (bytes), from the scene's schedules (scene.derived) and its sizes:

    run file  = snapshots * ((4 n + 5 c_gas) r + 6 n l + H)  (position, radius, velocity, angular
                                                           velocity per bead; voidage, pressure and
                                                           the 3 velocity components per gas cell;
                                                           H = SNAPSHOT_HEADERS, the HDF5 object
                                                           headers of a snapshot's groups and
                                                           datasets)
              + ceil(rows / C) C * 48 * 8                 (/series and /intruder: at most 48 columns
                                                           of 8 bytes a row, in chunks of C =
                                                           SERIES_CHUNK rows)
              + FILE_HEADERS                              (root attributes: the scene and the derived
                                                           quantities; the object headers of the
                                                           series and checkpoint datasets)
              + n (5 r + (36 + 3 S + 3 g + 3 i) l)        (the checkpoint: x radius mass; v w f t vp wp,
                + n (8 + 4 S)                              wall_dt (6 walls), hist_dt (S slots),
                                                           f_ext (g = 1 with gas), int_dt (i = 1 with
                                                           an intruder); pid, hist_n, hist_pid)
              + 6 c_gas r                                 (the checkpoint's gas fields)
    peak      = 2 run file                                (a flush copies the file, then renames)
    frames    = frames * W H 3                            (PNG frames, at most their raw RGB size)
    video     = frames / 10                               (the MP4 of the frames)

with n beads, c_gas gas cells, r and l the bytes of a "real" and a "low" field
(physics/layout.py: 8 and 8 for f64, 8 and 4 for mixed, 4 and 4 for f32), S the history
slots, snapshots = floor(S_end / s_snap) + 1 + (1 when the end is off the schedule) and rows
alike. The free space is statvfs's f_bavail * f_frsize (what an unprivileged process may use).
"""
from __future__ import annotations

import os

from ..errors import UsageError

MiB = 2 ** 20
SNAPSHOT_HEADERS = 10 * 1024  # bytes of HDF5 metadata of one snapshot (2-3 groups, 4-9 datasets)
FILE_HEADERS = 64 * 1024  # bytes of the root attributes and the series' and checkpoint's object headers
SERIES_CHUNK = 256  # rows per chunk of a series dataset (output/runfile.py writes them so)


def _scheduled(end_steps: int, every: int) -> int:
    """Outputs of a schedule over end_steps steps: step 0, each multiple, and an off-schedule end."""
    return end_steps // every + 1 + (1 if end_steps % every else 0)


def output_bytes(scene) -> dict:
    """{'run_file', 'peak', 'frames', 'total'}: the estimate of the module docstring (bytes);
    total = peak + frames (with the video)."""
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
    run_file = (snaps * ((4 * n + 5 * cells) * r + 6 * n * lo + SNAPSHOT_HEADERS) + rows * 48 * 8 + FILE_HEADERS
                + n * (5 * r + (36 + 3 * S + 3 * g + 3 * i) * lo) + n * (8 + 4 * S) + 6 * cells * r)
    frames = 0
    if "render" in d:
        from ..render.live import render_steps
        k = _scheduled(end, render_steps(scene))
        frames = k * d["render"]["width"] * d["render"]["height"] * 3
        frames += frames // 10
    return dict(run_file=run_file, peak=2 * run_file, frames=frames, total=2 * run_file + frames)


def free_bytes(folder: str) -> int | None:
    """Bytes free for this process in the file system of ``folder`` (None when it cannot be told)."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    return int(st.f_bavail) * int(st.f_frsize)


def check_room(scene, folder: str, run_path: str):
    """Refuse (UsageError, exit 2) a run whose estimated output exceeds the free space of
    ``folder``; a run file that the run continues or replaces counts as room already taken."""
    free = free_bytes(folder)
    if free is None:
        return
    est = output_bytes(scene)
    have = os.path.getsize(run_path) if os.path.isfile(run_path) else 0
    need = est["total"] - have
    if need > free:
        parts = f"a run file of about {est['run_file'] / MiB:.4g} MiB, twice that at a flush (copy and rename)"
        if est["frames"]:
            parts += f", frames and video up to {est['frames'] / MiB:.4g} MiB"
        raise UsageError(f"--out {folder}: the run's output needs about {need / MiB:.4g} MiB ({parts}) but "
                         f"the disk has {free / MiB:.4g} MiB free; free space, choose another --out, or "
                         "write less (output.snapshot_interval, time.end, render.interval)")
