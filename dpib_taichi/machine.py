"""What this machine can hold: its memory (the limit a run's memory estimate must stay under)
and, for a GPU arch, the GPU's.

Memory: the smallest of the physical memory (``MemTotal`` of /proc/meminfo, else
``os.sysconf``'s pages times page size) and the control group's limit (cgroup v2
``memory.max``, v1 ``memory.limit_in_bytes``: what a batch system such as Slurm or a container
gives the job). GPU: the total memory of CUDA device 0 through the driver (``cuDeviceTotalMem``,
no context is created), for the arches "cuda" and "gpu"; None where it cannot be told (no CUDA
driver, Vulkan, Metal), and nothing is checked then.
"""
from __future__ import annotations

import os

CGROUP_FILES = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")


def _meminfo_total() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return None


def _cgroup_limit() -> int | None:
    for path in CGROUP_FILES:
        try:
            with open(path) as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 1 << 60:  # "max" or a huge v1 value: no limit
            return int(text)
    return None


def memory_limit() -> tuple[int, str] | None:
    """(bytes, what they are) of the memory a run here may use, or None when unknown."""
    total, group = _meminfo_total(), _cgroup_limit()
    if group is not None and (total is None or group < total):
        return group, "the memory limit of this job's control group"
    if total is not None:
        return total, "this machine's memory"
    return None


def gpu_memory(arch: str) -> tuple[int, str] | None:
    """(bytes, what they are) of the GPU for arch "cuda" or "gpu", or None (other arches, no
    CUDA driver)."""
    if arch not in ("cuda", "gpu"):
        return None
    import ctypes
    try:
        cuda = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return None
    dev = ctypes.c_int()
    size = ctypes.c_size_t()
    name = ctypes.create_string_buffer(128)
    try:
        if cuda.cuInit(0) or cuda.cuDeviceGet(ctypes.byref(dev), 0):
            return None
        if cuda.cuDeviceTotalMem_v2(ctypes.byref(size), dev):
            return None
        cuda.cuDeviceGetName(name, 128, dev)
    except AttributeError:
        return None
    return int(size.value), f"the memory of the GPU {name.value.decode(errors='replace') or '0'}"
