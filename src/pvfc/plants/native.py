"""MuJoCo's period as an XLA FFI call: the compiled library, built once per machine.

:class:`pvfc.sim.driver.CompiledDriver` keeps a MuJoCo run inside one XLA program: each
control period the compiled Sensors ∘ Controller step and MuJoCo's substeps
(``mujoco_step.cc``, the steps of :meth:`pvfc.plants.mujoco.MujocoPlant.advance` in the
same order) follow each other without returning to Python. Per period this saves the
dispatch of a compiled call, the conversion of its outputs and the Python loop (about
100 µs of the 130 µs a period took on the 2-core machine; ``benchmarks/mujoco_speed.py``).

The C++ source is compiled on first use with the system's C++ compiler (``$CXX``, else
``c++``/``g++``) against the headers of the installed ``mujoco`` and ``jaxlib`` wheels and
linked to the wheel's ``libmujoco``, the same library the Python bindings use, so the
call steps the very ``MjData`` of the plant. The library is kept in pvfc's cache folder
under a name that hashes the source, the compiler command and the two wheels' versions;
it is written to a temporary name and renamed, so concurrent first runs are safe. The
folder is the compilation cache's with ``-native`` appended (``~/.cache/pvfc/jax-native``
by default; with ``PVFC_NO_CACHE=1`` a temporary folder per process, removed once the
library is loaded). Where
no compiler is found or the build fails, :func:`load` returns ``None`` with the reason
in :func:`unavailable_reason`, and the run falls back to the Python driver (same
results, slower). ``PVFC_MUJOCO_DRIVER=python`` forces that fallback.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from pvfc.runtime import Cache, cache_dir

#: the XLA FFI target name of the period call
TARGET = "pvfc_mujoco_advance"
SOURCE = Path(__file__).with_name("mujoco_step.cc")

#: the outcome of building the library, once per process: ok, reason, lib
_STATE = Cache(3)


def _compiler() -> str | None:
    for cand in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if cand and shutil.which(cand):
            return cand
    return None


def _folder() -> Path:
    base = cache_dir()
    if base is None:  # caching switched off: build per process in a temporary folder
        return Path(tempfile.mkdtemp(prefix="pvfc-native-"))
    return base.with_name(base.name + "-native")


def _command(cxx: str, out: Path) -> list[str]:
    import jax
    import mujoco

    mj = Path(mujoco.__file__).parent
    libs = sorted(mj.glob("libmujoco.so*")) + sorted(mj.glob("libmujoco*.dylib"))
    if not libs:
        raise FileNotFoundError(f"no libmujoco in {mj}")
    return [
        cxx, "-O2", "-std=c++17", "-shared", "-fPIC",
        f"-I{jax.ffi.include_dir()}", f"-I{mj / 'include'}",
        str(SOURCE), "-o", str(out),
        str(libs[0]), f"-Wl,-rpath,{mj}",
    ]  # fmt: skip


def build() -> Path:
    """The compiled library's path, building it if it is not in the cache yet.

    Returns
    -------
    Path
        The shared library.

    Raises
    ------
    RuntimeError
        No C++ compiler, or the build failed (the compiler's message included).
    """
    import jax
    import mujoco

    cxx = _compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler found ($CXX, c++, g++ or clang++)")
    folder = _folder()
    probe = _command(cxx, Path("OUT"))
    key = hashlib.sha256(
        "\n".join(
            [SOURCE.read_text(), " ".join(probe), mujoco.__version__, jax.__version__]
        ).encode()
    ).hexdigest()[:16]
    lib = folder / f"pvfc_mujoco_{key}.so"
    if lib.exists():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{lib.name}.", suffix=".tmp")
    os.close(fd)
    try:
        res = subprocess.run(_command(cxx, Path(tmp)), capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"building {SOURCE.name} failed:\n{res.stderr[-2000:]}")
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


def load() -> bool:
    """Build (once) and register the FFI target in this process.

    Returns
    -------
    bool
        True when :data:`TARGET` can be called; False (with :func:`unavailable_reason`)
        when the library cannot be built or loaded, or ``PVFC_MUJOCO_DRIVER=python``.
    """
    if "ok" in _STATE:
        return _STATE["ok"]
    if os.environ.get("PVFC_MUJOCO_DRIVER", "").strip().lower() == "python":
        _STATE.update(ok=False, reason="PVFC_MUJOCO_DRIVER=python")
        return False
    try:
        import ctypes

        import jax

        path = build()
        lib = ctypes.cdll.LoadLibrary(str(path))
        if cache_dir() is None:  # built in a temporary folder: it stays mapped once loaded
            shutil.rmtree(path.parent, ignore_errors=True)
        jax.ffi.register_ffi_target(
            TARGET, jax.ffi.pycapsule(lib.PvfcMujocoAdvance), platform="cpu"
        )
        _STATE.update(ok=True, reason=None, lib=lib)
    except (RuntimeError, OSError, AttributeError) as e:
        _STATE.update(ok=False, reason=str(e))
    return _STATE["ok"]


def unavailable_reason() -> str | None:
    """Why :func:`load` returned False (``None`` if it succeeded or was not called)."""
    return _STATE.get("reason")
