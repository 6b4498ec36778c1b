"""Compiled loop chunks kept on disk, so that a new process neither traces nor lowers a
loop it ran before (issue 15: the start-up of ``pvfc run``).

JAX's persistent compilation cache (:func:`pvfc.runtime.configure`) saves the XLA
compilation, but finds its entry by the lowered program: every new process still
traces the loop and lowers it to StableHLO first, 0.4-0.5 s of a warm ``pvfc run
paper`` on the 2-core machine. This module keeps the compiled chunk itself
(:func:`jax.experimental.serialize_executable.serialize`, ~0.85 MB; loading it takes
~0.12 s) in two levels:

* ``PROGRAM.bin``, the executable, named by the lowered program (its StableHLO text
  without locations), its arguments' and results' trees, and what else its compilation
  depends on (:func:`_machine`: the
  versions of Python, JAX, jaxlib, NumPy, SciPy and ml_dtypes, the XLA backend and the
  host CPU's features, ``XLA_FLAGS`` and JAX's configuration);
* ``LOOP.ref``, naming the program of a loop chunk by what is known without tracing
  (:func:`key`): the loop's ``structure`` (the whole scenario but its seed and words,
  with the duration: what :class:`~pvfc.sim.loop.ClosedLoop` already shares
  compilations by in a process), the chunk length, the arguments' tree, shapes and
  dtypes, and a digest of pvfc's own source besides the above.

A program with a custom call (LAPACK's solvers in the continuous-timing loop, a host
callback) is never stored: XLA registers the call's target when JAX lowers it, so a
process that loads the program without lowering it would call a null pointer. Its
``.ref`` holds :data:`UNSTORABLE` (as for a program that cannot be serialized), and
every process compiles it through JAX's cache as before.

The trees are part of a program's name because the file holds them and JAX rebuilds the
arguments with the stored one: two loops whose trees differ only by empty leaves (a
``None`` a new version of a part's state added) lower to the same program text, and a
process that loaded the other's file unflattened its arguments through a tree of
another layout: ``std::bad_cast`` or SIGSEGV inside ``deserialize_and_load`` (the
plugin test's ``pvfc run``, CI at 28ee3a4: every one of the 66 files stored by the
session-10 sources crashed a current process, each of the 79 stored since loaded).

A loop seen before loads its program without tracing; a new loop (another gain, say:
a parameter, not part of the program) is traced and lowered and finds the program of
an earlier loop. Only a freshly compiled executable is stored, compiled with JAX's
persistent cache switched off for that call: one that JAX loaded from its own cache
serializes without the kernels XLA:CPU compiled at load time and fails when run in
another process (``NOT_FOUND: Function … not found``, jaxlib 0.10.2). XLA's
compilation is deterministic, so a stored program computes the bits of one compiled
in the process (tested).

The folder is the compilation cache's with ``-aot`` appended (``~/.cache/pvfc/jax-aot``),
used only when :func:`pvfc.runtime.configure` switched that cache on; files are written
atomically, and the least recently used programs beyond :data:`MAX_PROGRAMS` are removed.
"""

import contextlib
import hashlib
import json
import os
import pickle
import platform
import sys
import threading
from pathlib import Path

import jax
import numpy as np

from pvfc.runtime import Cache, cache_dir
from pvfc.safeio.atomic import atomic_path

#: programs kept (~0.85 MB each, ~220 MB in all; a test suite run compiles ~60); the least
#: recently used beyond are removed
MAX_PROGRAMS = 256
_FORMAT = b"pvfc-aot-3"  # 3: trees in the program's name (2's files never found)
#: the ``.ref`` of a loop whose program is not stored (a custom call; not serializable)
UNSTORABLE = "none"
#: what a process computes once for its keys: the fixed environment, the source digest
_ENV = Cache(2)
_LOCK = threading.Lock()


def folder() -> Path | None:
    """Where chunks are kept, or ``None`` when the compilation cache is off (JAX's cache
    folder is not pvfc's: ``PVFC_NO_CACHE``, ``configure(cache=False)``, or none set)."""
    base = cache_dir()
    if base is None or jax.config.jax_compilation_cache_dir != str(base):
        return None
    return base.with_name(base.name + "-aot")


def _source_digest() -> str:
    root = Path(__file__).resolve().parents[1]  # the pvfc package
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.suffix in (".py", ".cc") and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _machine() -> str:
    """What a compilation depends on besides its program: the versions, the backend and
    host CPU, ``XLA_FLAGS`` and JAX's configuration, as JSON text (the fixed part
    computed once per process; JAX's configuration read on every call)."""
    if "fixed" not in _ENV:
        import importlib.metadata as md

        dev = jax.devices()[0]
        versions = {}
        for dist in ("jax", "jaxlib", "numpy", "scipy", "ml_dtypes"):
            try:
                versions[dist] = md.version(dist)
            except md.PackageNotFoundError:
                versions[dist] = None
        _ENV["fixed"] = {
            "python": sys.version,
            "versions": versions,
            "backend": [dev.platform, dev.device_kind, dev.client.platform_version],
            "devices": len(jax.devices()),
            "cpu": _cpu_flags(),
            "machine": platform.machine(),
        }
    conf = {k: repr(v) for k, v in jax.config.values.items()}
    return json.dumps([_ENV["fixed"], os.environ.get("XLA_FLAGS", ""), conf], sort_keys=True)


def _digest(*parts: str) -> str:
    h = hashlib.sha256(_FORMAT)
    for part in parts:
        b = part.encode()
        h.update(len(b).to_bytes(8, "little") + b)
    return h.hexdigest()


def key(structure: str, length: int, args) -> str:
    """The name of a loop chunk known without tracing it (``LOOP`` of ``LOOP.ref``).

    Parameters
    ----------
    structure : str
        The loop's structure key (:class:`~pvfc.sim.loop.ClosedLoop`).
    length : int
        Logged samples per chunk.
    args : pytree
        The chunk's arguments (their tree, shapes and dtypes enter the key).

    Returns
    -------
    str
    """
    if "source" not in _ENV:
        _ENV["source"] = _source_digest()
    leaves, tree = jax.tree.flatten(args)
    types = [(np.shape(x), _type_name(x)) for x in leaves]
    return _digest(structure, str(length), str(tree), repr(types), _ENV["source"], _machine())


def _type_name(x) -> str:
    """An argument leaf's dtype, or for a Python number its type's name."""
    if isinstance(x, np.ndarray | np.generic | jax.Array | jax.ShapeDtypeStruct):
        return str(x.dtype)
    return type(x).__name__


def _load(path: Path):
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    from jax.experimental import serialize_executable  # start-up: only with an entry

    try:
        payload, in_tree, out_tree = pickle.loads(blob)
        compiled = serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
    except Exception:  # a truncated or foreign file: compile instead, and drop it
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # recently used: kept by the pruning
    return compiled


def _write(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:  # concurrent writers: the last complete file wins
        Path(tmp).write_bytes(data)


def _compile_fresh(lowered):
    """``lowered.compile()`` with JAX's persistent cache off for the call."""
    from jax.experimental.compilation_cache import compilation_cache as cc  # start-up

    with _LOCK:
        was = bool(jax.config.jax_enable_compilation_cache)
        jax.config.update("jax_enable_compilation_cache", False)
        cc.reset_cache()
        try:
            return lowered.compile()
        finally:
            jax.config.update("jax_enable_compilation_cache", was)
            cc.reset_cache()


def compiled_chunk(structure: str | None, length: int, args, lower):
    """A loop chunk compiled: loaded from the folder, or lowered, compiled and stored.

    Parameters
    ----------
    structure : str or None
        The loop's structure key; ``None``: compiled in the process, nothing stored.
    length : int
        Logged samples per chunk.
    args : tuple
        The chunk's arguments (for :func:`key`).
    lower : callable
        ``lower() -> jax.stages.Lowered``: the chunk, traced and lowered.

    Returns
    -------
    jax.stages.Compiled
    """
    d = folder() if structure is not None else None
    if d is None:
        return lower().compile()
    ref = d / f"{key(structure, length, args)}.ref"
    try:
        name = ref.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        name = ""
    if name == UNSTORABLE:  # compiled in each process, through JAX's cache as before
        return lower().compile()
    if name.isalnum():
        compiled = _load(d / f"{name}.bin")
        if compiled is not None:
            return compiled
    lowered = lower()
    text = lowered.as_text()
    if "custom_call" in text:
        # a custom call (LAPACK's solvers, a host callback) is registered with XLA when
        # JAX lowers it: a process that loads the program without lowering it lacks the
        # registration and crashes in it (the continuous-timing loop's solve: SIGSEGV)
        _try_write(ref, UNSTORABLE)
        return lowered.compile()
    name = _digest(text, str(lowered.in_tree), str(lowered.out_tree), _machine())
    compiled = _load(d / f"{name}.bin")
    if compiled is not None:
        _try_write(ref, name)
        return compiled
    compiled = _compile_fresh(lowered)
    from jax.experimental import serialize_executable  # start-up: only when storing

    try:
        blob = pickle.dumps(serialize_executable.serialize(compiled))
    except (ValueError, NotImplementedError, TypeError, pickle.PicklingError):
        _try_write(ref, UNSTORABLE)  # closed-over constants, say
        return compiled
    try:
        _write(d / f"{name}.bin", blob)
        _prune(d)
        _write(ref, name.encode("ascii"))
    except OSError:
        pass  # not writable: compiled here
    return compiled


def _try_write(path: Path, text: str) -> None:
    with contextlib.suppress(OSError):
        _write(path, text.encode("ascii"))


def _prune(d: Path) -> None:
    for suffix, keep in ((".bin", MAX_PROGRAMS), (".ref", 8 * MAX_PROGRAMS)):
        # not the temporary files of writers at work (.NAME.XXXX.tmp.bin)
        files = [p for p in d.glob(f"*{suffix}") if not p.name.startswith(".")]
        files.sort(key=lambda p: p.stat().st_mtime)
        for old in files[: max(0, len(files) - keep)]:
            old.unlink(missing_ok=True)
