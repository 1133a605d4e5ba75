"""Output cost: seconds of one RunWriter.flush against the bytes the run has on disk.

    python -m benchmarks.output_flush [--beads 50000] [--flushes 20] [--repeats 3]
                                      [--old edc997b] [--dir DIR] [--out DIR]

A synthetic run without Taichi: each flush adds one series row, one snapshot of ``--beads`` beads
(position, velocity, angular velocity, radius; f64) and writes a checkpoint of the same beads in
the model's layout (x v w f t vp wp f_ext, radius mass, pid hist_n, and the contact histories
held as in the crater's checkpoint after the impact: 2.4 contacts a bead, a tenth of the beads
at a wall, 300 on the intruder), as ``dpib run`` does at each checkpoint interval (by default the
snapshot interval). The run is written ``--repeats`` times into fresh folders under ``--dir``
(default the system's temporary folder); a flush's figure is the median over the repeats.

Compared in the same run: the writer of this checkout (snapshot files, checkpoint file, a small
run.h5) and, with ``--old COMMIT`` (default edc997b, ``none`` to skip), the writer of that commit
(``git show COMMIT:dpib_taichi/output/runfile.py`` loaded as a module of this package), which
copies the whole run file at every flush. Reported per flush: the run's bytes on disk after it
and the flush seconds of each writer, and their ratio. The table goes to DIR/output.md.
"""
import argparse
import importlib.util
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import harness

PAGE_INTRO = ("What writing a run's output costs: a flush of the run folder "
              "(`python -m benchmarks.output_flush`).")


def old_writer(commit: str):
    """The RunWriter of dpib_taichi/output/runfile.py at ``commit``, loaded as a module of this package."""
    src = subprocess.run(["git", "show", f"{commit}:dpib_taichi/output/runfile.py"], cwd=harness.ROOT,
                         capture_output=True, text=True, check=True).stdout
    name = f"dpib_taichi.output._runfile_{commit}"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "dpib_taichi.output"
    sys.modules[name] = mod
    exec(compile(src, f"{commit}:dpib_taichi/output/runfile.py", "exec"), mod.__dict__)
    return mod.RunWriter


def folder_bytes(folder: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(folder) for f in files)


def payload(n: int, rng):
    snap = {"particles": dict(position=rng.random((n, 3)), velocity=rng.random((n, 3)),
                              angular_velocity=rng.random((n, 3)), radius=rng.random(n))}
    ck = {k: rng.random((n, 3)) for k in ("x", "v", "w", "f", "t", "vp", "wp", "f_ext")}
    held, walls, on = int(2.4 * n), n // 10, 300  # the crater's checkpoint after the impact
    ck.update(radius=rng.random(n), mass=rng.random(n), pid=np.arange(n, dtype=np.int32),
              hist_n=np.zeros(n, np.int32), hist_pid_held=np.zeros(held, np.int32),
              hist_dt_held=rng.random((held, 3)), wall_held=np.zeros((walls, 2), np.int32),
              wall_dt_held=rng.random((walls, 3)), int_held=np.arange(on, dtype=np.int32),
              int_dt_held=rng.random((on, 3)), step=np.int64(0),
              time=np.float64(0.0), max_overlap=np.float64(0.0), n_escaped=np.int64(0))
    return snap, ck


def one_run(writer_cls, folder: str, flushes: int, snap: dict, ck: dict) -> tuple[list, list]:
    """(flush seconds, bytes on disk after it) of one run of ``flushes`` flushes into ``folder``."""
    os.makedirs(folder)
    w = writer_cls(os.path.join(folder, "run.h5"), dict(scene="benchmark", status="running"))
    secs, sizes = [], []
    for k in range(flushes):
        w.add_row("series", dict(time=float(k), step=k, kinetic_energy=1.0, momentum=np.zeros(3)))
        w.add_snapshot(k, float(k), snap)
        ck["step"] = np.int64(k)
        t0 = time.perf_counter()
        w.flush(ck, dict(sim_time=float(k), steps=k))
        secs.append(time.perf_counter() - t0)
        sizes.append(folder_bytes(folder))
    shutil.rmtree(folder)
    return secs, sizes


def main(argv=None):
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beads", type=int, default=50000)
    ap.add_argument("--flushes", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--old", default="edc997b", help="commit of the writer to compare with; none: skip")
    ap.add_argument("--dir", default=None, help="folder for the runs' files (default: the temporary folder)")
    ap.add_argument("--out", default=None, help="folder of the results page (default benchmarks/results)")
    a = ap.parse_args(argv)
    info = harness.machine()
    from dpib_taichi.output.runfile import RunWriter
    writers = {"new": RunWriter}
    if a.old != "none":
        writers["old"] = old_writer(a.old)
    snap, ck = payload(a.beads, np.random.default_rng(1))
    base = tempfile.mkdtemp(prefix="dpib-output-flush.", dir=a.dir)
    fs = subprocess.run(["findmnt", "-n", "-o", "FSTYPE", "-T", base], capture_output=True, text=True,
                        check=False).stdout.strip() or "?"
    runs = {k: [] for k in writers}
    try:
        for r in range(a.repeats):
            for name, cls in writers.items():  # alternated, so that both see the same machine load
                runs[name].append(one_run(cls, os.path.join(base, f"{name}{r}"), a.flushes, snap, ck))
    finally:
        shutil.rmtree(base, ignore_errors=True)
    med = {k: [statistics.median(v[0][i] for v in runs[k]) for i in range(a.flushes)] for k in writers}
    size = {k: runs[k][0][1] for k in writers}
    header = ["flush", "on disk, MiB", "flush s"]
    if "old" in writers:
        header += ["old: on disk, MiB", "old: flush s", "old / new"]
    rows = []
    for i in range(a.flushes):
        row = [i + 1, harness.fmt(size["new"][i] / 2**20, ".1f"), harness.fmt(med["new"][i], ".3f")]
        if "old" in writers:
            row += [harness.fmt(size["old"][i] / 2**20, ".1f"), harness.fmt(med["old"][i], ".3f"),
                    harness.fmt(med["old"][i] / med["new"][i], ".2f")]
        rows.append(row)
    table = harness.markdown_table(header, rows)
    print(table)
    snap_mib = sum(v.nbytes for v in snap["particles"].values()) / 2**20
    ck_mib = sum(np.asarray(v).nbytes for v in ck.values()) / 2**20
    total = {k: sum(med[k]) for k in writers}
    body = (f"{a.beads:,} beads a snapshot ({snap_mib:.1f} MiB), a checkpoint of {ck_mib:.1f} MiB "
            f"(the crater's histories) at every flush, {a.flushes} flushes, median of {a.repeats} runs; "
            f"files on {fs}. \"new\": this checkout's writer (snapshot files, checkpoint file, run.h5 of "
            "rows and links); \"old\": the writer of " + (f"{a.old} (one run.h5, copied at every flush)"
                                                        if "old" in writers else "- (not run)") + ".\n\n"
            + table + "\n" + f"All {a.flushes} flushes: {total['new']:.2f} s"
            + (f" new, {total['old']:.2f} s old ({total['old'] / total['new']:.2f} x)." if "old" in writers else "."))
    print("wrote", harness.write_section("output", "Flush seconds against the run's size", body,
                                         harness.command("output_flush", argv),
                                         harness.machine_line(info=info) + f", {fs}", "Output", PAGE_INTRO,
                                         out=a.out))


if __name__ == "__main__":
    main()
