"""MkDocs hook: execute the tutorials (jupytext percent scripts) and put them on the site.

Each ``docs/tutorials/NAME.py`` (except ``__init__``-like helpers starting with ``_``) is
read with jupytext, run cell by cell in a fresh Python process (``run_tutorial.py`` beside
this file, matplotlib's Agg backend, its own empty working folder), and becomes the page
``tutorials/NAME.md``: the markdown cells, each code cell, what it printed and the figures
it drew. A cell that raises fails the build. Outputs are cached under
``$PVFC_DOCS_CACHE`` (default ``~/.cache/pvfc/docs``), keyed by the script, the runner and
pvfc's source, so a rebuild with nothing changed runs nothing; ``PVFC_DOCS_RERUN=1``
ignores the cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

HERE = Path(__file__).resolve().parent
RUNNER = HERE / "run_tutorial.py"
ROOT = HERE.parent.parent
TUTORIALS = HERE.parent / "tutorials"


def _cache_root() -> Path:
    base = os.environ.get("PVFC_DOCS_CACHE")
    return Path(base) if base else Path.home() / ".cache" / "pvfc" / "docs"


def _source_digest() -> str:
    # any change of pvfc (or of the runner) can change what a tutorial prints
    h = hashlib.sha256(RUNNER.read_bytes())
    for p in sorted((ROOT / "src" / "pvfc").rglob("*")):
        if p.suffix in {".py", ".yaml", ".cc"}:
            h.update(str(p.relative_to(ROOT)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _run(script: Path, digest: str) -> tuple[Path, float, bool]:
    key = hashlib.sha256((digest + script.read_text()).encode()).hexdigest()[:24]
    out = _cache_root() / f"{script.stem}-{key}"
    if (out / "page.md").is_file() and os.environ.get("PVFC_DOCS_RERUN") != "1":
        return out, 0.0, True
    out.parent.mkdir(parents=True, exist_ok=True)
    # a folder of this build's own: two builds at once (two checkouts) must not clear
    # each other's (they did: a CI clone's build and a work tree's, session 13)
    tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}.", suffix=".tmp", dir=out.parent))
    t0 = time.perf_counter()
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, str(RUNNER), str(script), str(tmp)],
        capture_output=True, text=True, env=env, cwd=tmp,
    )
    if proc.returncode != 0:
        raise PluginError(
            f"tutorial {script.name} failed (exit {proc.returncode}):\n"
            f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        )
    for old in out.parent.glob(f"{script.stem}-*"):
        # earlier versions' outputs and abandoned builds, once a day old (a younger one
        # may be another checkout's, in use)
        if old not in (tmp, out) and time.time() - old.stat().st_mtime > 86400:
            shutil.rmtree(old, ignore_errors=True)
    try:
        tmp.rename(out)
    except OSError:  # another build of the same version finished first: keep its
        shutil.rmtree(tmp, ignore_errors=True)
    return out, time.perf_counter() - t0, False


def on_files(files: Files, config) -> Files:
    """Add each executed tutorial's page and figures to the site's files."""
    scripts = sorted(p for p in TUTORIALS.glob("*.py") if not p.name.startswith("_"))
    digest = _source_digest()
    # two at a time: the project's machine has two cores
    with ThreadPoolExecutor(max_workers=2) as pool:
        done = list(pool.map(lambda s: _run(s, digest), scripts))
    timings = {}
    for script, (out, seconds, cached) in zip(scripts, done, strict=True):
        timings[script.stem] = "cached" if cached else f"{seconds:.1f} s"
        files.append(File.generated(
            config, f"tutorials/{script.stem}.md", content=(out / "page.md").read_text()
        ))
        for png in sorted(out.glob("*.png")):
            files.append(File.generated(
                config, f"tutorials/{script.stem}/{png.name}", abs_src_path=str(png)
            ))
    print("tutorials executed: " + json.dumps(timings), file=sys.stderr)
    return files
