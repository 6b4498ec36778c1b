"""JAX configuration shared by the package.

* float64 everywhere (ARCHITECTURE.md).
* A persistent compilation cache in the user's cache folder, so a second run of the
  same scenario structure does not compile again: ``$PVFC_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/pvfc/jax``, else ``~/.cache/pvfc/jax``; ``PVFC_NO_CACHE=1`` turns
  it off. A size limit switches on JAX's LRU cache with its file lock (``filelock``),
  which makes reads and writes safe when several processes share the folder. Every
  compilation is kept, the small ones too: a run also compiles some eighty small
  programs (checks, set-up, eager operations), about 1.7 s in all when each process
  compiles them again; from the cache a paper run takes 1.6 s end to end instead of
  3.9 s, for some 1 MB of disk.
* XLA:CPU's worker threads on one core. A pvfc run is a long loop of small kernels; on
  a small machine handing them between cores costs more than running them in parallel
  gains (measured on 2 cores: a paper run 0.40 s → 0.25 s, 64 batched 20 s runs
  5.6 s → 4.8 s). The CPU client is created while the process is pinned to one core,
  so its threads inherit that affinity; the affinity is then restored, so the caller's
  own threads keep every core. ``PVFC_XLA_THREADS=all`` keeps JAX's default. It takes
  effect only if pvfc is imported before JAX first runs anything.
"""

import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)


def cache_dir() -> Path | None:
    """The persistent compilation cache folder, or ``None`` when disabled."""
    if os.environ.get("PVFC_NO_CACHE", "").strip() not in ("", "0"):
        return None
    if os.environ.get("PVFC_CACHE_DIR"):
        return Path(os.environ["PVFC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pvfc" / "jax"


def _enable_cache() -> None:
    d = cache_dir()
    if d is None:
        return
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", 2 * 1024**3)


def _pin_xla_threads() -> None:
    if os.environ.get("PVFC_XLA_THREADS", "one").strip().lower() == "all":
        return
    if not hasattr(os, "sched_setaffinity"):
        return  # not Linux: leave JAX as it is
    try:
        cores = os.sched_getaffinity(0)
        if len(cores) < 2:
            return
        os.sched_setaffinity(0, {min(cores)})
        try:
            jax.devices("cpu")  # creates the CPU client and its thread pool now
        finally:
            os.sched_setaffinity(0, cores)
    except (OSError, RuntimeError):
        return


_enable_cache()
_pin_xla_threads()
