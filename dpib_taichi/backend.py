"""The one place that initialises Taichi: architecture, precision, threads, cache.

Every other module calls :func:`init` (idempotent for the same settings) and
never ``ti.init`` itself. Fields are never created at import time, so a
re-initialisation with other settings (``ti.reset``) leaves no dangling field.

``TI_ARCH`` in the environment would silently override the requested arch and
a missing GPU would silently fall back to the CPU; we refuse both and record
the arch actually used (:func:`arch_name`).

Floating point: on the CPU, strict IEEE arithmetic (``fast_math=False``: no
reassociation, no contraction into FMA, NaN tests kept), so a kernel's bits depend
only on its operations, not on what the compiler saw around them: the fused DEM
steps (DEM.advance) give the bits of single steps, whatever the output schedule
that splits a run. On a GPU, Taichi's fast math (the speed that matters there).

Compilation: on the CPU, Taichi's own IR optimisation passes are off
(``advanced_optimization=False``); LLVM still optimises every kernel. With them off the
results have the same bits and the stepping the same speed, and the fluid kernels
compile about 3.5x faster; every new grid compiles its kernels afresh, so compilation
is most of the test suite's time. On a GPU, Taichi's default.
"""
from __future__ import annotations

import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

ARCHES = ("cpu", "gpu", "cuda", "vulkan", "metal")
PRECISIONS = ("f64", "f32", "mixed")

_state: dict = {"settings": None, "arch": None}


class BackendError(RuntimeError):
    """The requested architecture or precision cannot be provided."""


def init(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
         debug: bool = False) -> str:
    """Initialise Taichi once; re-initialise only when the settings change.

    arch: one of ARCHES; precision: "f64", "f32" (the default float type of every field
    and kernel) or "mixed" (f64 default float, f32 for the fields of role "low":
    physics/layout.py); threads: CPU thread count (None: all cores).
    Returns the arch actually in use ("x64", "cuda", ...).
    """
    if arch not in ARCHES:
        raise BackendError(f"arch = {arch!r} is not one of {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise BackendError(f"precision = {precision!r} is not one of {', '.join(PRECISIONS)}")
    import taichi as ti  # here, so that the command line reads ARCHES without starting Taichi

    settings = (arch, precision, threads, debug)
    if _state["settings"] == settings:
        return _state["arch"]
    if _state["settings"] is not None:
        ti.reset()
    env_arch = os.environ.pop("TI_ARCH", None)
    if env_arch:
        print(f"note: ignoring TI_ARCH={env_arch}; the arch comes from the scene/CLI")
    ti_arch = {"cpu": ti.cpu, "gpu": ti.gpu, "cuda": ti.cuda,
               "vulkan": ti.vulkan, "metal": ti.metal}[arch]
    kwargs = dict(arch=ti_arch, default_fp=ti.f32 if precision == "f32" else ti.f64,
                  default_ip=ti.i32, enable_fallback=False, offline_cache=True,
                  debug=debug, log_level=ti.WARN, random_seed=0, fast_math=arch != "cpu",
                  advanced_optimization=arch != "cpu")
    if threads is not None and arch == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    try:
        ti.init(**kwargs)
    except Exception as exc:  # Taichi raises plain RuntimeErrors for a missing device
        _state["settings"] = None
        raise BackendError(f"cannot start Taichi on arch = {arch!r}: {exc}") from None
    _state["settings"] = settings
    _state["generation"] = _state.get("generation", 0) + 1
    _state["arch"] = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    return _state["arch"]


def generation() -> int:
    """How many times Taichi has been (re)initialised in this process. A re-initialisation
    destroys every field allocated before it: whoever keeps fields across calls (model.build's
    reuse cache) must drop them when this number changes."""
    return _state.get("generation", 0)


def arch_name() -> str | None:
    """The arch actually in use, or None before :func:`init`."""
    return _state["arch"]


def precision() -> str | None:
    s = _state["settings"]
    return None if s is None else s[1]


def np_real():
    """The numpy float type matching the Taichi default float (f64 under "mixed")."""
    import numpy as np
    return np.float64 if precision() != "f32" else np.float32
