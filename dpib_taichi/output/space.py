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
    run.h5     = ceil(rows / C) C (96 + 88 g + 184 i)     (/series and /intruder: the bytes of their
                                                           rows, in chunks of C = SERIES_CHUNK rows;
                                                           g = 1 with gas, i = 1 with an intruder)
               + FILE_HEADERS + snapshots * LINK_BYTES    (root attributes: the scene and the derived
                                                           quantities; the series' object headers; a
                                                           link per snapshot)
    checkpoint = n (5 r + (18 + 3 g) l) + 8 n            (x radius mass (real); v w f t vp wp, f_ext
                                                           (low); pid, hist_n)
               + (4 + 3 l) min(S, HELD_PER_BEAD) n        (the contact histories held, each by its
                                                           owner: a partner id and a displacement)
               + (8 + 3 l) n_wall + i (4 + 3 l) n_int     (the bead-wall and bead-intruder histories
                                                           held: beads within d of a wall face,
                                                           n_wall = n min(1, sum over the wall faces of
                                                           d / L, the bed's depth for z-), and at most
                                                           n_int = 4 ((D + d) / d)^2 beads on the
                                                           intruder (i = 1 with one))
               + 6 c_gas r                                (its gas fields)
               + 4 kB + 512 (20 + 7 g + 19 i)             (its file's headers: the superblock, one per
                                                           dataset)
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

import math
import os
import re

from ..errors import UsageError

MiB = 2 ** 20
SNAPSHOT_HEADERS = 12 * 1024  # bytes of HDF5 metadata of one snapshot file (2-3 groups, 4-9 datasets)
FILE_HEADERS = 48 * 1024  # bytes of run.h5's root attributes and the series' object headers (measured: 40 kB)
LINK_BYTES = 256  # bytes of run.h5 per snapshot link (the link message and its share of the group)
# bytes of the checkpoint file's superblock, and of each dataset's object header (measured: 12.3 kB
# for 19 datasets, 22 kB for 42)
CHECKPOINT_HEADERS, DATASET_HEADER = 4 * 1024, 512
SERIES_CHUNK = 256  # rows per chunk of a series dataset (output/runfile.py writes them so)
# contacts held per bead in the checkpoint, each by its owner: half the coordination number of a
# jammed frictional packing (4.5 to 6) (measured: 1.9 in a settled bed, 2.4 after the crater impact)
HELD_PER_BEAD = 3
# bytes of a row of /series (DEM), what the gas adds to it, and a row of /intruder (measured)
ROW_BYTES, ROW_BYTES_GAS, ROW_BYTES_INTRUDER = 96, 88, 184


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


def _beads_at_walls(scene, n: int) -> int:
    """Beads within a mean diameter of a wall face (module docstring): n times the sum over the
    wall faces of d / L (the box's side, or for z- the depth of the beads packed at a solid
    fraction 0.6 over the floor), at most n."""
    if n == 0:
        return 0
    d, dd = scene.data, scene.derived
    dm = float(dd["d_mean"])
    L = [float(x) for x in d["domain"]["size"]]
    depth = min(L[2], n * math.pi / 6.0 * dm ** 3 / (0.6 * L[0] * L[1]))
    share = 0.0
    for face in d["domain"]["walls"]:
        share += dm / (depth if face == "z-" else L["xyz".index(face[0])])
    return int(math.ceil(n * min(1.0, share)))


def _beads_on_intruder(scene, n: int) -> int:
    """At most 4 ((D + d) / d)^2 beads touch the intruder (discs of diameter d on a sphere of
    diameter D + d, packed at most at the density of the plane), at most n."""
    if "intruder" not in scene.data or n == 0:
        return 0
    dm, D = float(scene.derived["d_mean"]), float(scene.data["intruder"]["diameter"])
    return min(n, int(math.ceil(4.0 * ((D + dm) / dm) ** 2)))


def _sizes(scene):
    """(n beads, gas cells, r, l, g, i): the counts and byte widths of the module docstring."""
    d = scene.data
    from ..physics.layout import role_bytes
    widths = role_bytes(d["time"]["precision"])
    cells = math.prod(int(c) for c in d["fluid"]["cells"]) if "fluid" in d else 0
    return (int(scene.derived["n_beads"]), cells, widths["real"], widths["low"], int("fluid" in d),
            int("intruder" in d))


def _checkpoint_arrays(scene) -> int:
    """Bytes of the checkpoint's arrays, without its file's headers (module docstring)."""
    n, cells, r, lo, g, i = _sizes(scene)
    S = int(scene.data["contact"]["slots"])
    return (n * (5 * r + (18 + 3 * g) * lo) + 8 * n + (4 + 3 * lo) * min(S, HELD_PER_BEAD) * n
            + (8 + 3 * lo) * _beads_at_walls(scene, n) + i * (4 + 3 * lo) * _beads_on_intruder(scene, n)
            + 6 * cells * r)


def output_bytes(scene) -> dict:
    """{'snapshots', 'run_h5', 'checkpoint', 'run_file' (the run folder), 'peak', 'frames', 'total'}:
    the estimate of the module docstring (bytes); total = peak + frames (with the video)."""
    d, dd = scene.data, scene.derived
    n, cells, r, lo, g, i = _sizes(scene)
    end = int(dd["end_steps"])
    snaps = _scheduled(end, int(dd["snapshot_steps"]))
    rows = _scheduled(end, int(dd["series_steps"]))
    rows = -(-rows // SERIES_CHUNK) * SERIES_CHUNK
    snapshots = snaps * ((4 * n + 5 * cells) * r + 6 * n * lo + SNAPSHOT_HEADERS)
    run_h5 = rows * (ROW_BYTES + ROW_BYTES_GAS * g + ROW_BYTES_INTRUDER * i) + FILE_HEADERS + snaps * LINK_BYTES
    checkpoint = _checkpoint_arrays(scene) + CHECKPOINT_HEADERS + DATASET_HEADER * (20 + 7 * g + 19 * i)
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


# bytes of the process before any field: Python, numpy, h5py, Taichi and its compiled kernels;
# the renderer's imports and kernels add HOST_RENDER (measured on x64 by benchmarks/paper_segment.py:
# the crater scene's peak resident memory, its bed prepared in another process, less its fields
# and the copies counted below: 0.22 GiB without the renderer, 0.30 GiB with it)
HOST_BASELINE, HOST_RENDER = 256 * MiB, 80 * MiB


def host_bytes(scene) -> int:
    """The host memory of a run beyond its fields (scene.derived["memory_bytes"]), at its peak:
    at a flush, when a snapshot and the checkpoint are held as numpy arrays at once (bytes):

        HOST_BASELINE (+ HOST_RENDER with a renderer)   (the process itself)
        + 80 n                                          (the scene's bead arrays, kept: position,
                                                          velocity, angular velocity, radius, f64)
        + 2 n (4 r + 6 l) + 8 n + 5 c_gas r             (a snapshot's bead arrays and their copies in
                                                          pid order, the order; its gas fields)
        + checkpoint - its headers + i 6 n l + 18 n     (the checkpoint's arrays (above); the
                                                          intruder history and its copy by pid; the
                                                          wall masks and offsets of the gathers)

    On the CPU the fields are host memory too: the peak resident memory is about memory_bytes
    + host_bytes. On a GPU the fields are the device's and this is the host's alone."""
    n, cells, r, lo, g, i = _sizes(scene)
    return int(HOST_BASELINE + HOST_RENDER * int("render" in scene.data) + 80 * n + 2 * n * (4 * r + 6 * lo)
               + 8 * n + 5 * cells * r + _checkpoint_arrays(scene) + i * 6 * n * lo + 18 * n)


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
