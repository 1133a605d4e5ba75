"""The benchmarks' shared harness: environment, machine description, timing, results pages.

Every benchmark runs from the repository root as a module, ``python -m benchmarks.NAME``, and
writes what it measured into a section of a results page, ``benchmarks/results/PAGE.md``: the
section names the command that reproduces it, the date and the machine, and is replaced in
place when the command runs again (the rest of the page is left as it is). ``--out DIR`` on a
benchmark writes its pages under DIR instead.
"""
from __future__ import annotations

import datetime
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HERE = ROOT / "benchmarks"
RESULTS = HERE / "results"
CACHE = HERE / ".cache"  # git-ignored: prepared beds, LAMMPS data and logs


def setup_env():
    """Environment every benchmark needs before Taichi is imported (no version check over the
    network, matplotlib without a display)."""
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    os.environ.setdefault("MPLBACKEND", "Agg")


setup_env()


def init(arch: str = "cpu", precision: str = "f64", threads: int | None = None) -> str:
    """Taichi on arch at precision (threads: CPU threads, default all); returns the arch used."""
    from dpib_taichi import backend
    return backend.init(arch, precision, threads=threads)


def sync():
    """Wait for the device (a no-op on the CPU backend's synchronous launches)."""
    import taichi as ti
    ti.sync()


# ------------------------------------------------------------------ machine
def machine() -> dict:
    """What ran the benchmark: CPU model, cores, load average at the call, Python, Taichi,
    and the GPU when nvidia-smi reports one."""
    info = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version()}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        info["load"] = os.getloadavg()[0]
    except OSError:
        pass
    try:
        import taichi as ti
        info["taichi"] = ti.__version__ if isinstance(ti.__version__, str) else ".".join(map(str, ti.__version__))
    except ImportError:
        pass
    if shutil.which("nvidia-smi"):
        try:
            gpu = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=20, check=False).stdout.strip()
            if gpu:
                info["gpu"] = gpu.splitlines()[0]
        except (OSError, subprocess.SubprocessError):
            pass
    return info


def machine_line(arch: str | None = None, threads: int | None = None, precision: str | None = None,
                 info: dict | None = None) -> str:
    """One line for a results section, e.g. "AMD EPYC, 2 cores (load average 1.9 at the start),
    Python 3.11.7, Taichi 1.7.4 on x64, 2 threads, f64". info: a :func:`machine` taken earlier
    (at the start of the run, for its load average)."""
    m = info or machine()
    parts = [f"{m['cpu']}, {m['cores']} cores"
             + (f" (load average {m['load']:.1f} at the start)" if "load" in m else "")]
    if "gpu" in m:
        parts.append(f"GPU {m['gpu']}")
    parts.append(f"Python {m['python']}")
    tai = f"Taichi {m.get('taichi', '?')}"
    if arch:
        tai += f" on {arch}"
    parts.append(tai)
    if threads is not None or arch in (None, "x64", "arm64", "cpu"):
        n = threads or m["cores"]
        parts.append(f"{n} thread{'s' if n != 1 else ''}")
    if precision:
        parts.append(precision)
    return ", ".join(parts)


def revision(rev: str) -> str:
    """The short hash of the git revision ``rev`` of this checkout; exits with a message if there
    is none."""
    p = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, capture_output=True, text=True)
    if p.returncode or not p.stdout.strip():
        raise SystemExit(f"{rev!r} is not a git revision of {ROOT}")
    return p.stdout.strip()


def export_revision(rev: str, dest: str, paths=("dpib_taichi",)):
    """The folders ``paths`` of the git revision ``rev`` into ``dest`` (``git archive``), so that a
    benchmark can run that version with ``dest`` first on PYTHONPATH."""
    archive = subprocess.run(["git", "archive", rev, *paths], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", dest], input=archive.stdout, check=True)


def today() -> str:
    return datetime.date.today().isoformat()


def command(module: str, argv) -> str:
    """The command line that reproduces a run: ``python -m benchmarks.MODULE ARGS``."""
    return " ".join(["python", "-m", f"benchmarks.{module}", *map(shlex.quote, argv)])


def argv_of(argv) -> list:
    """The arguments a benchmark's main() was called with (sys.argv[1:] when None)."""
    return list(sys.argv[1:] if argv is None else argv)


# ------------------------------------------------------------------ timing
@dataclass
class Timing:
    """Wall seconds of repeated runs of the same work."""
    seconds: list = field(default_factory=list)

    @property
    def min(self) -> float:
        return min(self.seconds)

    @property
    def median(self) -> float:
        return statistics.median(self.seconds)

    @property
    def max(self) -> float:
        return max(self.seconds)

    def ms(self, per: float = 1.0, spec: str = ".2f") -> str:
        """"min / median / max" in milliseconds per `per` units of work (e.g. steps)."""
        return " / ".join(format(1e3 * v / per, spec) for v in (self.min, self.median, self.max))


def repeat(fn, times: int = 3, warmup: int = 0, device_sync: bool = True) -> Timing:
    """Run fn() warmup times untimed, then `times` times timed (wall clock, with a device sync
    before the clock stops)."""
    for _ in range(warmup):
        fn()
    t = Timing()
    for _ in range(times):
        t0 = time.perf_counter()
        fn()
        if device_sync:
            sync()
        t.seconds.append(time.perf_counter() - t0)
    return t


# ------------------------------------------------------------------ results pages
def markdown_table(header, rows) -> str:
    """A markdown table from a header (list of column names) and rows (lists of cells); a "|"
    inside a cell (|x| for an absolute value) is escaped."""
    def line(cells):
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
    return "\n".join([line(header), "|" + "---|" * len(header)] + [line(r) for r in rows]) + "\n"


def page_path(page: str, out: str | os.PathLike | None = None) -> Path:
    return Path(out or RESULTS) / f"{page}.md"


def write_section(page: str, title: str, body: str, cmd: str, machine_text: str,
                  page_title: str | None = None, intro: str = "", out=None, date: str | None = None) -> Path:
    """Replace the section ``## title`` of results page ``page`` (up to the next ``## ``
    heading) by the command, the date and machine, and body; add it at the end if absent.
    A new page starts with ``# page_title`` and intro. Returns the page's path."""
    path = page_path(page, out)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = path.read_text() if path.exists() else f"# {page_title or page}\n\n" + (intro.rstrip() + "\n\n" if intro else "")
    lines = text.splitlines(keepends=True)
    head = f"## {title}"
    new = [head + "\n", "\n", f"    {cmd}\n", "\n", f"{date or today()}; {machine_text}.\n", "\n",
           body.rstrip("\n") + "\n"]
    start = next((i for i, ln in enumerate(lines) if ln.rstrip("\n") == head), None)
    if start is None:
        if lines and lines[-1].strip():
            lines.append("\n")
        out_lines = lines + new
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        tail = lines[end:]
        out_lines = lines[:start] + new + (["\n"] if tail else []) + tail
    path.write_text("".join(out_lines))
    return path


def fmt(v, spec: str = ".3g") -> str:
    """A number for a table cell ("-" for None and non-finite values)."""
    import math
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    if isinstance(v, (int, float)):
        return format(v, spec)
    return str(v)
