"""solver: Taichi fields and kernels for explicit time integration.

`init_taichi` is the one place that calls `ti.init`; only entry points call it.
"""
from __future__ import annotations

import os

_INITIALISED: dict = {}


def init_taichi(arch: str = "cpu", threads: int | None = None, debug: bool = False) -> str:
    """Initialise Taichi once per process; return the arch actually used.

    arch: 'cpu' | 'cuda' | 'auto' ('auto' tries CUDA and falls back to the CPU).
    threads: CPU threads (default: all cores, or $THORAX_THREADS).
    """
    from ..errors import BackendError, UsageError

    key = (arch, threads, debug)
    env = os.environ.get("THORAX_THREADS", "").strip() if threads is None else ""
    # checked before Taichi is imported and on every call, so a bad value is reported even when
    # Taichi already runs (int() raised a bare ValueError that did not name the variable)
    if env and not (env.isdigit() and env.isascii()):
        raise UsageError(f"THORAX_THREADS={os.environ['THORAX_THREADS']!r}: expected a number of CPU threads "
                         "(a whole number >= 0; 0 or unset: all cores)")
    if _INITIALISED:
        return _INITIALISED["arch"]
    import taichi as ti

    if env:
        threads = int(env)
    kwargs = dict(default_fp=ti.f32, default_ip=ti.i32, log_level=ti.WARN, debug=debug,
                  offline_cache=True)
    if threads:
        kwargs["cpu_max_num_threads"] = int(threads)
    want = {"cpu": ti.cpu, "cuda": ti.cuda, "auto": ti.gpu}.get(arch)
    if want is None:
        raise UsageError(f"unknown arch {arch!r}; use cpu, cuda or auto")
    if os.environ.get("THORAX_VERBOSE"):
        ti.init(arch=want, **kwargs)
    else:  # Taichi prints "[Taichi] Starting on arch=..." unconditionally; `thorax --verbose` shows it
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(arch=want, **kwargs)
    used = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    if arch == "cuda" and used != "cuda":
        raise BackendError("CUDA was asked for but Taichi started on " + used)
    _INITIALISED.update(arch=used, key=key)
    return used


def reset_taichi() -> str:
    """A fresh Taichi runtime with the settings of the last `init_taichi` (for test suites: every
    field and kernel made so far becomes invalid). Returns the arch."""
    import taichi as ti

    if not _INITIALISED:
        raise RuntimeError("reset_taichi before init_taichi")
    arch, threads, debug = _INITIALISED["key"]
    ti.reset()
    _INITIALISED.clear()
    return init_taichi(arch, threads, debug)
