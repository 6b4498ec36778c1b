"""pvfc's process runtime: JAX's configuration (:func:`configure`), thread placement,
signal handling, the garbage collector, warnings, the ``pvfc`` script's ending and one
bounded cache type (:class:`Cache`) for every module-level cache.

JAX configuration
-----------------

``import pvfc`` changes nothing in JAX. :func:`configure` (which the CLI and every public
entry point call for you, :func:`ensure_x64`) does five things, and a sixth on request:

* **float64** (``jax_enable_x64``): pvfc's identities hold to ~1e-10 and its runs are
  bit-reproducible only in double precision (ARCHITECTURE.md). Every public entry point
  (the fields, :mod:`pvfc.core`, :func:`pvfc.simulate`, :func:`pvfc.simulate_batch`, the
  analysis, the study) calls :func:`ensure_x64` on first use: :func:`configure` unless
  it was called already, so nothing needs calling first; a process that turned float64
  off gets a clear error from :func:`require_x64` instead of a float32 result. Arrays
  handed in as float32 (or integers) are promoted to float64: a float32 value is exact
  in float64, so the computation runs from exactly the values given, in double precision.
* **A persistent compilation cache** in the user's cache folder, so a second run of the
  same scenario structure does not compile again: ``$PVFC_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/pvfc/jax``, else ``~/.cache/pvfc/jax``; ``PVFC_NO_CACHE=1`` or
  ``cache=False`` turns it off. A size limit switches on JAX's LRU cache with its file
  lock (``filelock``), which makes reads and writes safe when several processes share the
  folder. Every compilation is kept, the small ones too: a run also compiles some
  eighty small programs (checks, set-up, eager operations), about 1.7 s in all when each
  process compiles them again. An unwritable folder gives one warning and no cache.
* **Placement of XLA:CPU's worker threads** (``threads``). A pvfc run is a long loop of
  small kernels; on a small machine handing them between cores costs more than running
  them in parallel gains (measured on 2 cores: a paper run 0.40 s → 0.25 s). With
  ``threads="one"`` the CPU client is created while the process is pinned to one core,
  so its threads inherit that affinity; the affinity is then restored, so the caller's
  own threads keep every core. The core is ``cpu`` if given, else ``$PVFC_CPU``, else
  a core that no other pvfc process of this user holds, starting from the one the
  process runs on now (:func:`claim_core`: a lock on one file per core in
  ``$TMPDIR/pvfc-cores-UID``, held until the process ends, even when it is killed);
  when every core is held, the current one. Two pvfc processes started at once so get
  a core each: taking the current core alone, both often took the same one, and their
  loops, overlapping for 6 s, ran 1.70× slower than a lone one's (benchmarks/
  two_at_once.py). ``threads="all"`` (or ``PVFC_XLA_THREADS=all``)
  keeps JAX's default. Placement can only be chosen before JAX creates its CPU client:
  if something in the process already ran JAX, the threads stay where they are and
  :func:`configure` says so in its return value (``"threads": "unchanged"``).
* **Synchronous dispatch** (``jax_cpu_enable_async_dispatch`` off, ``"sync": True``):
  a compiled call runs on the calling thread instead of being handed to an XLA worker
  and waited for. pvfc waits for every result at once, so asynchrony buys nothing,
  and the hand-off between threads costs ~100 µs a call here: the MuJoCo driver makes
  one small call per control period (measured on 2 cores: 160 → 57 µs a period for
  the call and its output). Like the placement, it must be chosen before the CPU
  client exists; afterwards ``"sync"`` reports the process's setting.
* **Each run loop compiled into one kernel** (``loop_kernel``). By default XLA:CPU's
  runtime dispatches a loop body's kernels one at a time: a paper control period is
  about 290 of them, some 30 ns each, so the dispatching cost more than the
  arithmetic. XLA:CPU's small-while-loop pass instead compiles a ``while`` loop whose
  buffers total fewer bytes than ``xla_cpu_small_while_loop_byte_threshold`` (1 kB by
  default) into one function. :func:`configure` raises that threshold to
  :data:`LOOP_KERNEL_BYTES` through ``XLA_FLAGS`` (``--xla_backend_extra_options``),
  so every pvfc loop chunk is one kernel: 10.7 → 3.4 µs a paper control period, and
  2.3 µs with :func:`pvfc.linalg.sin` and ``cos`` (benchmarks/results.md, "Session
  7"; the numba floor of the same period is 2.0 µs). XLA itself leaves loops that call
  a library as they were (the continuous timing's LAPACK solve, MuJoCo). The arithmetic
  is the same, but LLVM sees the whole period at once and rounds it differently from
  the kernel-by-kernel build: the paper's positions over 60 s differ by ≤ 3.2e-12 m; a
  closed loop that amplifies rounding (sensor noise with quantized encoders, an
  unstable gain) ends elsewhere within its noise. Each build is bit-reproducible.
  ``loop_kernel=False`` (or ``PVFC_LOOP_KERNEL=0``) keeps XLA's default; an
  ``XLA_FLAGS`` that sets the threshold itself is left alone.
  Like the placement, it takes effect only before JAX creates its CPU client:
  afterwards ``"loop_kernel"`` says ``"unchanged"``.
* **Contraction of ``a·b + c``** (``fma``). XLA:CPU compiles with LLVM's
  ``AllowFPOpFusion = Fast`` (fixed in its compiler), so wherever LLVM sees a multiply
  and an add in one kernel it may fuse them into one FMA instruction, rounded once:
  the same equation rounds differently in a different program (the one-kernel loop
  against the period cut into the programs of :mod:`pvfc.deploy`, a jitted ``a*b + c``
  against NumPy's on 246 of 1000 random inputs). ``fma=False`` (or ``PVFC_FMA=0``)
  caps the instruction set at AVX (``--xla_cpu_max_isa=AVX`` in ``XLA_FLAGS``), which
  has no FMA: every operation is rounded once, as NumPy's, whatever the surrounding
  program, and the period cut at the wire computes ``pvfc run``'s arrays bit for bit
  (tests/test_processes.py). It costs speed: the paper's loop 0.100 → 0.122–0.135 s,
  a batch lane 0.11–0.12 → 0.128–0.137 s (benchmarks/results.md, "Session 14"), so
  the default keeps FMA. x86 only (on other machines FMA belongs to the base
  instruction set): ``"fma"`` says ``"unavailable"``. An ``XLA_FLAGS`` that sets
  ``xla_cpu_max_isa`` itself is left alone (``"XLA_FLAGS"``); after JAX created its
  CPU client, ``"unchanged"``.

Process runtime
---------------

What a script (``pvfc``, ``python -m pvfc``) or a long-running caller needs of the
process: :func:`pin_to_xla_core` (the calling thread on XLA's core),
:func:`terminate_cleanly` (SIGTERM as ``SystemExit``, so a killed run cleans up),
:func:`recorded_warnings` and :func:`distinct_warnings` (each warning once, with its
count), :func:`rare_full_collections` (garbage-collector tuning),
:func:`keep_freed_memory` (a batch worker's large blocks reused, not mapped afresh) and
:func:`run_script` / :func:`exit_promptly` (a prompt ending without the interpreter's
teardown).

Caches
------

Every module-level cache of pvfc is a :class:`Cache`: bounded (its ``limit``),
insertion- or LRU-ordered, with a ``clear()``; :func:`clear_caches` empties them all.
"""

from __future__ import annotations

import contextlib
import gc
import os
import platform
import signal
import sys
import threading
import warnings
from collections import OrderedDict
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import NoReturn


class Cache(MutableMapping):
    """A bounded mapping: pvfc's one type for a module-level cache.

    At most :attr:`limit` entries are kept; storing one more first drops the oldest
    (insertion order, or least recently used with ``lru=True``). :meth:`clear` empties
    it; :func:`clear_caches` empties every cache of the package. Each module's caches
    are ``Cache`` objects, never a bare ``dict``, so that none can grow without bound
    (tests/test_runtime.py checks every module of ``src/pvfc``). Reads and writes take
    a lock: the batch's threads and the AOT cache share some of them.

    Parameters
    ----------
    limit
        The most entries kept (≥ 1).
    lru
        Order by last use (a read counts) instead of by insertion.
    on_evict
        Called with ``(key, value)`` for each value that leaves the cache: dropped by
        the bound, replaced by another value, deleted (``del``, :meth:`pop`) or cleared
        (e.g. to close a file the entry holds).
    """

    def __init__(self, limit: int, *, lru: bool = False, on_evict=None) -> None:
        if int(limit) < 1:
            raise ValueError(f"a Cache holds at least one entry, got limit={limit!r}")
        self.limit = int(limit)
        self.lru = bool(lru)
        self._on_evict = on_evict
        self._data: OrderedDict = OrderedDict()
        self._lock = threading.RLock()

    def __getitem__(self, key):
        with self._lock:
            value = self._data[key]
            if self.lru:
                self._data.move_to_end(key)
            return value

    def __setitem__(self, key, value) -> None:
        with self._lock:
            if key in self._data:
                old = self._data[key]
                self._data.move_to_end(key)
                if old is not value:
                    self._drop(key, old)
            else:
                while len(self._data) >= self.limit:
                    self._drop(*self._data.popitem(last=False))
            self._data[key] = value

    def __delitem__(self, key) -> None:
        with self._lock:
            self._drop(key, self._data.pop(key))

    def __contains__(self, key) -> bool:
        with self._lock:
            return key in self._data

    def __iter__(self):
        with self._lock:
            return iter(list(self._data))

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"Cache(limit={self.limit}, lru={self.lru}, entries={len(self._data)})"

    def _drop(self, key, value) -> None:
        if self._on_evict is not None:
            self._on_evict(key, value)

    def put(self, key, value):
        """``self[key] = value`` (dropping the oldest entry at the bound); returns ``value``.

        Parameters
        ----------
        key, value
            The entry.
        """
        self[key] = value
        return value

    def clear(self) -> None:
        """Drop every entry (each through ``on_evict``)."""
        with self._lock:
            while self._data:
                self._drop(*self._data.popitem(last=False))


def clear_caches() -> int:
    """Empty every :class:`Cache` of the modules of pvfc imported so far.

    The compiled programs, parsed scenarios, field speeds and period maps are
    computed again when next needed; the core locks this process holds are released
    (:func:`claim_core`), and :func:`configure` applies its settings again on its next
    call, reporting what it finds (``"threads": "unchanged"`` once JAX runs). Results
    do not change: every cache holds only what is computed again bit for bit.

    Returns
    -------
    int
        The number of caches emptied.
    """
    n = 0
    for name, module in list(sys.modules.items()):
        if module is None or not (name == "pvfc" or name.startswith("pvfc.")):
            continue
        for value in list(vars(module).values()):
            if isinstance(value, Cache):
                value.clear()
                n += 1
    return n


#: :func:`configure`'s outcome (its five keys), kept for the process's later calls
_STATE = Cache(8)


#: XLA:CPU's option for the largest loop (bytes of its buffers) compiled as one kernel
LOOP_KERNEL_OPTION = "xla_cpu_small_while_loop_byte_threshold"
#: the threshold :func:`configure` sets: 1 GiB, above any loop chunk pvfc builds (a
#: batch chunk of 64 paper runs holds ~80 MB of log rows)
LOOP_KERNEL_BYTES = 2**30


def cache_dir() -> Path | None:
    """The persistent compilation cache folder, or ``None`` when disabled."""
    if os.environ.get("PVFC_NO_CACHE", "").strip() not in ("", "0"):
        return None
    if os.environ.get("PVFC_CACHE_DIR"):
        return Path(os.environ["PVFC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pvfc" / "jax"


def _enable_cache(jax) -> str | None:
    d = cache_dir()
    if d is None:
        return None
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        warnings.warn(
            f"compilation cache {str(d)!r} is not writable ({e.strerror}); running without it",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", 2 * 1024**3)
    return str(d)


def _current_cpu() -> int | None:
    """The core this process last ran on (field 39 of ``/proc/self/stat``)."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            text = f.read()
        return int(text.rsplit(")", 1)[1].split()[36])
    except (OSError, ValueError, IndexError):
        return None


#: the core locks this process holds (open files: a lock lasts while its file is open)
_HELD = Cache(max(os.cpu_count() or 1, 1), on_evict=lambda cpu, fd: _close(fd))


def _close(fd: int) -> None:
    """Close a core lock's file (which releases the lock)."""
    with contextlib.suppress(OSError):
        os.close(fd)


def core_lock_folder() -> Path:
    """Where the per-core locks of :func:`claim_core` live: ``$TMPDIR/pvfc-cores-UID``."""
    import tempfile  # start-up: only when placing threads

    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"pvfc-cores-{uid}"


def _lock(cpu: int) -> bool:
    """Take core ``cpu``'s lock (without waiting); True if this process holds it now."""
    import fcntl  # start-up: only when placing threads

    if cpu in _HELD:
        return True
    d = core_lock_folder()
    try:
        d.mkdir(mode=0o700, exist_ok=True)
        fd = os.open(d / f"core{cpu}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _HELD[cpu] = fd
    return True


def claim_core(cores, first: int | None = None) -> int | None:
    """A core of ``cores`` that no other pvfc process of this user holds, now held by
    this process until it ends; ``None`` when every one is held (or no lock can be
    made). ``first`` is tried first, then the others in order.

    The lock is ``flock`` on one file per core in :func:`core_lock_folder`: the kernel
    drops it when the process ends, however it ends, so a killed run leaves no stale
    claim.

    Parameters
    ----------
    cores
        The cores this process may use.
    first
        The core to try first (the current one).

    Returns
    -------
    int or None
    """
    for cpu in sorted(cores, key=lambda c: (c != first, c)):
        if _lock(cpu):
            return cpu
    return None


def _backends_initialized(jax) -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def _pin_xla_threads(jax, cpu: int | None) -> str:
    if not hasattr(os, "sched_setaffinity"):
        return "default"  # not Linux: leave JAX as it is
    if _backends_initialized(jax):
        return "unchanged"
    try:
        cores = os.sched_getaffinity(0)
        if len(cores) < 2:
            return "default"
        if cpu is None and os.environ.get("PVFC_CPU", "").strip():
            cpu = int(os.environ["PVFC_CPU"])
        if cpu is None:
            here = _current_cpu()
            cpu = claim_core(cores, here)
            if cpu is None:  # every core is held: share the one this process is on
                cpu = here
        else:
            _lock(cpu)  # so that a pvfc process started later takes another core
        if cpu not in cores:
            cpu = min(cores)
        os.sched_setaffinity(0, {cpu})
        try:
            jax.devices("cpu")  # creates the CPU client and its thread pool now
        finally:
            os.sched_setaffinity(0, cores)
    except (OSError, RuntimeError, ValueError):
        return "default"
    return f"core {cpu}"


def pin_thread(cpu: int | None) -> None:
    """Keep the calling thread on core ``cpu`` (``None``, or not Linux: nothing).

    With synchronous dispatch a compiled loop runs on the thread that calls it, so a
    worker process whose XLA threads :func:`configure` placed on its own core pins the
    thread that runs its tasks there too.

    Parameters
    ----------
    cpu
        The core.
    """
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {cpu})


def _sync_dispatch(jax) -> bool:
    """Run compiled calls on the calling thread (``jax_cpu_enable_async_dispatch`` off)."""
    if _backends_initialized(jax):
        # a flag without an attribute of its own on jax.config (JAX 0.10)
        return not bool(jax.config.read("jax_cpu_enable_async_dispatch"))
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True


def _loop_kernel(jax, on: bool) -> str:
    """Add :data:`LOOP_KERNEL_OPTION` to ``XLA_FLAGS`` before the CPU client exists."""
    flags = os.environ.get("XLA_FLAGS", "")
    if LOOP_KERNEL_OPTION in flags:
        return "XLA_FLAGS"
    if not on:
        return "off"
    if _backends_initialized(jax):
        return "unchanged"
    option = f"{LOOP_KERNEL_OPTION}={LOOP_KERNEL_BYTES}"
    tokens = flags.split()
    for i, tok in enumerate(tokens):
        # XLA reads one --xla_backend_extra_options: extend the caller's, keep its options
        if tok.startswith("--xla_backend_extra_options="):
            tokens[i] = f"{tok},{option}"
            break
    else:
        tokens.append(f"--xla_backend_extra_options={option}")
    os.environ["XLA_FLAGS"] = " ".join(tokens)
    return "one kernel"


#: XLA:CPU's option that caps the instruction set (AVX has no FMA: ``fma=False``)
FMA_OPTION = "xla_cpu_max_isa"


def _fma(jax, on: bool) -> str:
    """Add ``--xla_cpu_max_isa=AVX`` to ``XLA_FLAGS`` for ``fma=False`` (module docstring)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if FMA_OPTION in flags:
        return "XLA_FLAGS"
    if on:
        return "on"
    if platform.machine().lower() not in ("x86_64", "amd64", "i686", "i386"):
        return "unavailable"
    if _backends_initialized(jax):
        return "unchanged"
    os.environ["XLA_FLAGS"] = f"{flags} --{FMA_OPTION}=AVX".strip()
    return "off"


def placed_core() -> int | None:
    """The core :func:`configure` put XLA's threads on (``"threads": "core N"``), or
    ``None`` (not configured yet, or the threads not placed)."""
    placed = _STATE.get("threads", "")
    return int(placed.split()[1]) if placed.startswith("core ") else None


@contextlib.contextmanager
def on_xla_core():
    """Within the block, the calling thread runs on the core of XLA's threads
    (``configure()["threads"]`` ``"core N"``); its affinity is restored on leaving.
    Elsewhere (threads not placed, not Linux) it changes nothing.

    With synchronous dispatch a compiled loop runs on the thread that calls it. Left
    free to move, the loops of two processes (each with its own core, :func:`claim_core`)
    could still be put on one core by the scheduler (two processes running the paper
    over and over: one of them 1.5× slower in one sitting of three)."""
    core = placed_core()
    if core is None or not hasattr(os, "sched_setaffinity"):
        yield
        return
    try:
        was = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {core})
    except OSError:
        yield
        return
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, was)


def configure(
    *,
    x64: bool = True,
    cache: bool = True,
    threads: str | None = None,
    cpu: int | None = None,
    loop_kernel: bool | None = None,
    fma: bool | None = None,
) -> dict:
    """Configure JAX for pvfc (idempotent: later calls return the first call's outcome).

    Parameters
    ----------
    x64
        Enable float64 (required by every compiled part of pvfc).
    cache
        Use the persistent compilation cache (see the module docstring).
    threads
        ``"one"`` (XLA's worker threads on one core), ``"all"`` (JAX's default) or
        ``None``: ``$PVFC_XLA_THREADS`` if set, else ``"one"``.
    cpu
        The core for ``threads="one"`` (default: ``$PVFC_CPU``, else a core no other pvfc
        process holds, :func:`claim_core`).
    loop_kernel
        Compile each loop into one kernel (module docstring); ``None``: on unless
        ``$PVFC_LOOP_KERNEL`` is ``0``.
    fma
        Let XLA contract ``a·b + c`` into FMA instructions (module docstring); ``None``:
        on unless ``$PVFC_FMA`` is ``0``.

    Returns
    -------
    dict
        ``{"x64": bool, "cache": folder or None, "sync": bool, "threads": placement,
        "loop_kernel": "one kernel" | "off" | "XLA_FLAGS" | "unchanged", "fma": "on" |
        "off" | "XLA_FLAGS" | "unavailable" | "unchanged"}``.
    """
    if _STATE:
        return dict(_STATE)
    import jax

    if threads is None:
        threads = os.environ.get("PVFC_XLA_THREADS", "one").strip().lower() or "one"
    if threads not in ("one", "all"):
        raise ValueError(f"threads must be 'one' or 'all', got {threads!r}")
    if x64:
        jax.config.update("jax_enable_x64", True)
    _STATE["x64"] = bool(jax.config.jax_enable_x64)
    if loop_kernel is None:
        loop_kernel = os.environ.get("PVFC_LOOP_KERNEL", "1").strip() not in ("0", "false", "no")
    _STATE["loop_kernel"] = _loop_kernel(jax, loop_kernel)
    if fma is None:
        fma = os.environ.get("PVFC_FMA", "1").strip() not in ("0", "false", "no")
    _STATE["fma"] = _fma(jax, fma)
    _STATE["cache"] = _enable_cache(jax) if cache else None
    _STATE["sync"] = _sync_dispatch(jax)
    _STATE["threads"] = _pin_xla_threads(jax, cpu) if threads == "one" else "default"
    return dict(_STATE)


def ensure_x64() -> None:
    """What every public entry point of pvfc calls first: :func:`configure` with its
    defaults unless it was called already, then :func:`require_x64`.

    The fields, :class:`pvfc.core.MechanicalSystem`, :class:`pvfc.core.PVFC`,
    :func:`pvfc.core.simulate`, :func:`pvfc.simulate`, :func:`pvfc.simulate_batch`, the
    analysis and the study call it when an object is constructed or a function is
    called, so that a user's first call computes in float64 without a prior
    :func:`configure` (``import pvfc`` itself still changes nothing). A process that
    switched float64 off (``configure(x64=False)``, or ``jax_enable_x64`` set back to
    False) gets :func:`require_x64`'s error instead of a float32 result. After the first
    call it costs a length test and one read of JAX's flag.

    Raises
    ------
    RuntimeError
        If ``jax_enable_x64`` is off after the call.
    """
    if not _STATE:
        configure()
    require_x64()


def require_x64() -> None:
    """Raise a clear error when JAX runs in float32 (pvfc needs float64).

    Raises
    ------
    RuntimeError
        If ``jax_enable_x64`` is off.
    """
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "pvfc needs float64 in JAX (jax_enable_x64 is off in this process): call "
            "pvfc.configure() first (or jax.config.update('jax_enable_x64', True))"
        )


def pin_to_xla_core() -> None:
    """Keep the calling thread on the core of XLA's threads (after :func:`configure`).

    With synchronous dispatch the loop runs on the calling thread. Left free to move,
    the ``pvfc run`` command's thread shared a core with the start-up of another
    ``pvfc run`` (whose XLA threads compile on one core while its main thread runs on
    the other): two runs at once were up to +50 % slower each. The CLI calls it after
    the figure process started, which keeps every core.
    """
    configure()
    pin_thread(placed_core())


@contextlib.contextmanager
def terminate_cleanly():
    """Within the block, SIGTERM raises ``SystemExit(128 + SIGTERM)``, so that the
    ``finally`` clauses of a killed run run (its staging folder is removed); the previous
    handler is restored on leaving. Outside the main thread it changes nothing (Python
    handles signals there only).
    """

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def recorded_warnings():
    """Within the block every warning is recorded (none printed, repeats included) into
    the list the block receives; :func:`distinct_warnings` then sums it up."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield caught


#: JAX's messages of a compilation cache it cannot use, by their beginnings
_CACHE_ERRORS = ("Error reading persistent compilation cache", "Error writing persistent")


def distinct_warnings(caught) -> list[str]:
    """Each distinct message of ``caught`` once, with its count (``" (×n)"``) when
    repeated: a run can repeat one hundreds of times, e.g. a compilation-cache error for
    every compiled program (said once, as "the compilation cache cannot be used").

    Parameters
    ----------
    caught
        Recorded warnings (:func:`recorded_warnings`, ``warnings.catch_warnings``).

    Returns
    -------
    list of str
        The messages, in the order of their first occurrence.
    """
    counts: dict[str, int] = {}
    for w in caught:
        text = str(w.message)
        if text.startswith(_CACHE_ERRORS):
            text = "the compilation cache cannot be used: " + text.split(": ", 1)[-1]
        counts[text] = counts.get(text, 0) + 1
    return [text + (f" (×{n})" if n > 1 else "") for text, n in counts.items()]


#: middle-generation collections per full collection in a script (:func:`rare_full_collections`)
GC_FULL_EVERY = 1000


def rare_full_collections() -> None:
    """Make the garbage collector's full collections rare (its third threshold 10 →
    :data:`GC_FULL_EVERY`).

    Each full collection walks every object of the imported modules (JAX, NumPy,
    Matplotlib) and took 67 ms; the three a ``pvfc run paper`` made cost 0.2 s and
    found 183 objects. The young generations are collected as before, and the
    simulation itself allocates no Python objects per period.
    """
    young, middle, _ = gc.get_threshold()
    gc.set_threshold(young, middle, GC_FULL_EVERY)


#: glibc's ``mallopt`` parameters (``<malloc.h>``)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: blocks below this size come from the heap, and stay there when freed
#: (:func:`keep_freed_memory`)
KEEP_FREED_BELOW = 1 << 30


def keep_freed_memory() -> bool:
    """In this process, let glibc serve blocks below :data:`KEEP_FREED_BELOW` from its
    heap and keep the memory freed there (``M_MMAP_THRESHOLD``, ``M_TRIM_THRESHOLD``),
    instead of mapping each large block afresh and returning it when freed.

    By default glibc maps a large block afresh (or, below its dynamic threshold, trims
    the freed top of its heap back to the kernel), so the next such block's pages fault
    in again, each zeroed by the kernel. A study's chunk of 16 `experiment` lanes
    allocates large blocks throughout: each compiled call returns 23 MB of rows (ten
    calls a run), and the rows' variables are copied out of them. With this setting a
    1000-variant study's workers took 6.0 M minor faults instead of 14.3 M and 17.5 s
    of system time instead of 32.3 s (benchmarks/results.md "Session 21"); which blocks
    the faults were is a guess, not measured. The batch's worker processes call this at
    their start, a study's Dask workers before each chunk (it only sets two numbers);
    the memory they keep is what one chunk needs at its peak.

    Returns
    -------
    bool
        Whether both settings took (``False`` where the C library has no ``mallopt``
        or refuses them: not glibc).
    """
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, KEEP_FREED_BELOW)) and bool(
        mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
    )


def exit_code(e: SystemExit) -> int:
    """The exit status of ``e``, as the interpreter gives it (``sys.exit("message")``:
    the message printed on stderr, status 1).

    Parameters
    ----------
    e
        The exception that ended a command.

    Returns
    -------
    int
    """
    if e.code is None or isinstance(e.code, int):
        return e.code or 0
    print(e.code, file=sys.stderr)
    return 1


def exit_promptly(code: int) -> NoReturn:
    """End the process now with ``code``, skipping the interpreter's teardown.

    The teardown (freeing every module, JAX's compiled programs, MLIR contexts and
    thread pools) took 0.5–0.9 s of a ``pvfc run`` and writes nothing (issue 15;
    ``benchmarks/results.md``). So, when no other thread is running, the ``atexit``
    handlers run (the logging, multiprocessing and JAX ones), the standard streams are
    flushed, and the process ends with :func:`os._exit`. With another thread still
    running, the interpreter exits normally (``sys.exit``: it waits for the thread).

    Parameters
    ----------
    code
        The exit status.
    """
    import atexit

    if threading.active_count() > 1:
        sys.exit(code)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed pipe: nothing left to flush into
            stream.flush()
    os._exit(code)


def run_script(command: Callable[[], object]) -> NoReturn:
    """Run a script's ``command`` as the ``pvfc`` script does: rare full collections
    (:func:`rare_full_collections`), then the command, then :func:`exit_promptly` with
    its exit status (:func:`exit_code`). An exception other than ``SystemExit``
    propagates as usual.

    Parameters
    ----------
    command
        The script's body (e.g. the Typer application called with its program name).
    """
    rare_full_collections()
    try:
        command()
        code = 0
    except SystemExit as e:
        code = exit_code(e)
    exit_promptly(code)
