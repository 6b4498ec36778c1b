"""The documentation: the README fits on a screen, every command in it and in docs/ runs,
the API reference names every public name, and the built site works in a browser.

Command blocks are the ``bash`` and ``console`` fences of README.md and docs/*.md (in a
``console`` block the lines after ``$ ``). A block preceded by ``<!-- no-run: reason -->``
is not run; the reason is on the page. Each block runs in one fresh folder (a symlink
``src`` to the repository's, so paths like ``src/pvfc/scenarios/presets/paper.yaml``
resolve), its commands in order, so a later command reads what an earlier one wrote.
What the test changes, and why:

* ``python3 -m pip install …`` segments of an ``&&`` chain are left out: the project is
  installed (editable) where the tests run, and installing again is the CI's first step;
* ``pvfc run`` of a scenario gets ``--duration 0.5`` unless it names one (≤ 5 s in the
  pages): the command and its options are the page's, only the simulated time is short;
* ``ruff …`` runs in the repository, not in the fresh folder;
* a line's comment ``# exit code N`` is the exit code it must give (0 otherwise);
* a ``pvfc …`` segment with no shell syntax in it runs in one Python process per test
  process that the test starts (:data:`RUNNER`), through the script's own Typer
  application and exit status (:func:`pvfc.runtime.exit_code`), its words split as the
  shell splits them, in the block's folder: an interpreter for each command paid JAX's
  start-up and each program's compilation again (the blocks took 113 s of the suite's
  1533 s of tests in the session-18 profile). The README's block still runs in bash,
  as a new user runs it: the script, its entry point and a fresh process.
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import re
import selectors
import shlex
import shutil
import subprocess
import sys
import threading
import time
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from browser import BASE_FLAGS, CHROMIUM, assert_not_blank, chromium, screenshot

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
FENCE = re.compile(r"(?P<before>(?:<!--[^\n]*-->\n)?)```(?P<lang>bash|console)\n(?P<body>.*?)\n```",
                   re.S)  # fmt: skip
NO_RUN = re.compile(r"<!--\s*no-run:\s*(?P<why>\S[^\n]*?)\s*-->")
PIP = re.compile(r"^python3? -m pip install\b")


def command_blocks() -> list[tuple[str, list[str] | None, str]]:
    """``(id, commands or None, no-run reason)`` of every command block of the pages."""
    blocks = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for k, m in enumerate(FENCE.finditer(text)):
            ident = f"{page.relative_to(ROOT)}#{k}"
            no_run = NO_RUN.search(m["before"])
            if no_run:
                blocks.append((ident, None, no_run["why"]))
                continue
            lines = m["body"].split("\n")
            if m["lang"] == "console":
                lines = [ln[2:] for ln in lines if ln.startswith("$ ")]
            joined, commands = "", []
            for ln in lines:
                if not ln.strip() or (not joined and ln.lstrip().startswith("#")):
                    continue
                if ln.rstrip().endswith("\\"):
                    joined += ln.rstrip()[:-1] + " "
                    continue
                commands.append(joined + ln)
                joined = ""
            blocks.append((ident, commands, ""))
    return blocks


def _expected_code(command: str) -> int:
    m = re.search(r"#\s*exit code (\d+)", command)
    return int(m.group(1)) if m else 0


def _short(segment: str) -> str:
    """``pvfc run SCENARIO …`` with a short duration, unless it names one or re-runs a file."""
    words = segment.split()
    if words[:2] == ["pvfc", "run"] and "--duration" not in words and not (
        len(words) > 2 and words[2].endswith(".nc")
    ):
        return segment.rstrip() + " --duration 0.5"
    return segment


def _prepare(command: str) -> str | None:
    """The shell line the test runs for a page's command (None: nothing left to run)."""
    code = command.split("#")[0] if "#" in command and "'" not in command else command
    kept = [_short(s.strip()) for s in code.split("&&") if not PIP.match(s.strip())]
    return " && ".join(kept) if kept else None


BLOCKS = command_blocks()


def test_readme_fits_on_a_screen():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, len(lines)


def test_readme_links_resolve():
    """The README's links into the site's sources (docs/…) name files that exist."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    assert len(links) >= 15
    for link in links:
        if "://" not in link:
            assert (ROOT / link).is_file(), link


def test_every_block_is_run_or_says_why_not():
    assert len(BLOCKS) >= 15
    for ident, commands, why in BLOCKS:
        assert commands or len(why) > 10, ident  # a reason a reader can follow


def test_the_two_commands_are_in_the_readme_and_in_ci():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "python3 -m pip install -e . && pvfc run paper --out runs/paper" in readme
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    for part in ("ruff check .", "python3 -m pytest -q -n 2", "mkdocs build --strict",
                 '"-m slow"', '".[test,docs]"'):
        assert part in ci
    tests = ('python3 -m pip install -e ".[test,docs]" && ruff check . && mkdocs build --strict'
             ' && python3 -m pytest -q -n 2 && python3 -m pytest -q -n 2 -m slow')
    assert tests in readme


@pytest.mark.parametrize(("ident", "commands", "why"), [b for b in BLOCKS if b[1]],
                         ids=[b[0] for b in BLOCKS if b[1]])  # fmt: skip
def test_command_block_runs(ident, commands, why, tmp_path, pvfc_runner):
    (tmp_path / "src").symlink_to(ROOT / "src")
    env = dict(os.environ, MPLBACKEND="Agg")
    for command in commands:
        line = _prepare(command)
        if line is None:
            continue
        cwd = ROOT if line.startswith("ruff") else tmp_path
        segments = [seg.strip() for seg in line.split(" && ")]
        if ident.startswith("README") or not all(_plain_pvfc(seg) for seg in segments):
            p = subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True,
                               text=True, timeout=300)  # fmt: skip
            code, said = p.returncode, f"{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
        else:
            for seg in segments:  # as `&&` does: on to the next while each succeeds
                code, said = pvfc_runner(shlex.split(seg)[1:], cwd)
                if code != 0:
                    break
        assert code == _expected_code(command), f"{ident}: {line!r} gave exit {code}\n{said}"


#: one process for the pages' ``pvfc`` commands: each line read from stdin is a JSON
#: ``[argv, cwd]``; the command runs as ``pvfc.cli:main`` runs it (``app(argv,
#: prog_name="pvfc")``, its ``SystemExit`` read by ``runtime.exit_code``) with its
#: output captured, and its answer is one line after ``_ANSWER``: ``[code, output]``
#: (the line marked: a figure process may write on the same stdout).
_ANSWER = "\x1epvfc-answer\x1e"
RUNNER = f"""
import contextlib, io, json, os, sys, traceback
from pvfc.cli import app
from pvfc.runtime import exit_code
for line in sys.stdin:
    argv, cwd = json.loads(line)
    os.chdir(cwd)
    said = io.StringIO()
    with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
        try:
            app(argv, prog_name="pvfc")
            code = 0
        except SystemExit as e:
            code = exit_code(e)
        except BaseException:
            traceback.print_exc()
            code = 99
    print({_ANSWER!r} + json.dumps([code, said.getvalue()[-4000:]]), flush=True)
"""


def _plain_pvfc(segment: str) -> bool:
    """A ``pvfc`` command with no redirection, pipe, substitution or variable in it."""
    return segment.startswith("pvfc ") and not re.search(r"[|;<>`$]", segment)


@pytest.fixture(scope="module")
def pvfc_runner():
    """``run(argv, cwd) -> (exit code, output)`` of ``pvfc ARGV`` in :data:`RUNNER`'s
    process (started on first use, ended with the module)."""
    proc = None

    def run(argv: list[str], cwd: Path) -> tuple[int, str]:
        nonlocal proc
        if proc is None:
            proc = subprocess.Popen([sys.executable, "-c", RUNNER], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True, env=dict(os.environ, MPLBACKEND="Agg"))  # fmt: skip
        proc.stdin.write(json.dumps([argv, str(cwd)]) + "\n")
        proc.stdin.flush()
        seen = []
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while sel.select(timeout=300):
                line = proc.stdout.readline()
                if not line:
                    break
                if line.startswith(_ANSWER):
                    code, said = json.loads(line[len(_ANSWER):])
                    return code, said
                seen.append(line)
        raise AssertionError(f"pvfc {shlex.join(argv)}: no answer in 300 s\n{''.join(seen)}")

    yield run
    if proc is not None:
        proc.stdin.close()
        proc.wait(timeout=60)


# -- the API reference -------------------------------------------------------------------
def _reference_text() -> str:
    return "\n".join(p.read_text(encoding="utf-8") for p in (DOCS / "reference").glob("*.md"))


def test_every_public_name_is_in_the_reference():
    import pvfc

    ref = _reference_text()
    targets = set(re.findall(r"^::: (\S+)", ref, re.M))
    for name in pvfc.__all__:
        if name == "__version__":
            assert "pvfc.__version__" in ref
            continue
        assert any(t.rsplit(".", 1)[-1] == name for t in targets), name
    # every module of the package: on a static page, inside a subpackage rendered on one,
    # or on the page docs/hooks/reference.py generates (reference/other.md)
    sys.path.insert(0, str(DOCS / "hooks"))
    try:
        import reference as hook
    finally:
        sys.path.pop(0)
    generated = set(hook.uncovered(ref))
    found = {info.name for info in pkgutil.walk_packages(pvfc.__path__, "pvfc.")
             if not any(part.startswith("_") for part in info.name.split("."))}  # fmt: skip
    assert found <= set(hook.modules())
    for name in sorted(found):
        assert hook.covered(name, targets) or name in generated, name
    for t in sorted(targets):  # a package rendered whole renders its __all__: all defined
        try:
            module = importlib.import_module(t)
        except ModuleNotFoundError:
            continue  # a function or class, not a module
        for name in getattr(module, "__all__", []):
            assert hasattr(module, name), (t, name)


# -- the site in a browser ----------------------------------------------------------------
def _site_is_fresh(site: Path) -> bool:
    """The built site is newer than every source of it (pages, tutorials, config, pvfc)."""
    index = site / "index.html"
    if not index.is_file() or not (site / "search" / "search_index.json").is_file():
        return False
    built = index.stat().st_mtime
    sources = [ROOT / "mkdocs.yml", *DOCS.rglob("*"), *(ROOT / "src" / "pvfc").rglob("*.py")]
    return all(p.stat().st_mtime < built for p in sources
               if p.is_file() and "__pycache__" not in p.parts)  # fmt: skip


class _Handler(SimpleHTTPRequestHandler):
    """The site's files, and ``/__wait``: a request answered after 0.5 s.

    Headless Chromium's virtual time runs the page's timers without waiting, so a page
    is dumped before the search's web worker (real time) has built its index; while a
    request is pending virtual time stands still, so the probe polls ``/__wait`` until
    the page shows what it waits for.
    """

    def do_GET(self):
        if self.path.startswith("/__wait"):
            time.sleep(0.5)
            self.send_response(200)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        super().do_GET()

    def log_message(self, *args):
        pass


_PROBE = """<script>(function(){var n=0;function poll(){var r=(%s)();
if(r!==null||n>60){var el=document.createElement('pre');el.id='pvfc-probe';
el.textContent=JSON.stringify(r);document.body.appendChild(el);return;}
n++;fetch('/__wait').then(poll);}window.addEventListener('load',poll);})();</script>"""


def _probe(site: Path, base: str, page: str, query: str, check_js: str, tmp: Path):
    """Open ``page`` (a folder of the site) with ``query``; ``check_js`` is a JavaScript
    function returning null (not yet) or the value the test reads."""
    import json

    src = site / page / "index.html"
    probed = site / page / "probed.html"
    probed.write_text(src.read_text(encoding="utf-8").replace(
        "</body>", _PROBE % check_js + "</body>"), encoding="utf-8")  # fmt: skip
    try:
        p = chromium(["--virtual-time-budget=10000", "--dump-dom",
                      f"{base}/{page}/probed.html{query}"], tmp, BASE_FLAGS, 90)  # fmt: skip
    finally:
        probed.unlink()
    m = re.search(r'<pre id="pvfc-probe">(.*?)</pre>', p.stdout, re.S)
    assert m, p.stdout[-3000:]
    import html

    return json.loads(html.unescape(m.group(1)))


_SEARCH = """function(){var a=document.querySelectorAll('.md-search-result__link');
return a.length?Array.prototype.map.call(a,function(x){return x.getAttribute('href')}):null}"""
_PARAMS = """function(){var s=document.getElementById('pvfc.simulate');if(!s)return null;
var d=s.parentElement;var t=d.querySelectorAll('table code, ul code');
return Array.prototype.map.call(t,function(x){return x.textContent})}"""
_IMAGES = """function(){var i=document.querySelectorAll('article img');
var ok=Array.prototype.filter.call(i,function(x){return x.complete&&x.naturalWidth>100});
return (i.length&&ok.length===i.length)?[i.length,ok.length]:null}"""


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_site_in_chromium(tmp_path):
    """Build the site (or reuse a fresh build), serve it on the loopback and open it."""
    pytest.importorskip("mkdocs")
    site = ROOT / "site"
    if not _site_is_fresh(site):
        p = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict"], cwd=ROOT,
                           capture_output=True, text=True, timeout=600)  # fmt: skip
        assert p.returncode == 0, p.stderr[-4000:]
    # the five tutorials ran in the build: each page has its figures, and they are files
    tutorials = sorted(p.stem for p in (DOCS / "tutorials").glob("*.py"))
    assert len(tutorials) >= 5
    for name in tutorials:
        page = (site / "tutorials" / name / "index.html").read_text(encoding="utf-8")
        figures = re.findall(r'<img[^>]*src="([^"]+\.png)"', page)
        assert figures, name
        for src in figures:
            assert (site / "tutorials" / name / src).resolve().is_file(), (name, src)
    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(_Handler, directory=str(site)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        # the search (the local plugin's index, in a web worker): ?q= types the query
        hits = _probe(site, base, "getting-started", "?q=energy_guard", _SEARCH, tmp_path)
        assert hits and any("energy_guard" in h and "/reference/" in h for h in hits), hits
        # the API page of pvfc.simulate renders its parameters
        params = _probe(site, base, "reference", "", _PARAMS, tmp_path)
        for name in ("scenario", "duration", "progress", "check", "stream_to"):
            assert name in params, (name, params)
        # a tutorial page shows its figures, loaded
        images = _probe(site, base, "tutorials/reproduce_paper", "", _IMAGES, tmp_path)
        assert images and images[0] >= 2, images
        for name, url in (("home", "/"), ("reference", "/reference/"),
                          ("tutorial", "/tutorials/reproduce_paper/")):  # fmt: skip
            png = tmp_path / f"{name}.png"
            img = screenshot(base + url, png, tmp_path, (1280, 1600), 5000, BASE_FLAGS, 90)
            assert_not_blank(img)
            if os.environ.get("PVFC_DOCS_FIGURES") == "1":
                shutil.copy(png, DOCS / "figures" / f"site_{name}.png")
    finally:
        server.shutdown()


# -- the strict build refuses a broken page ----------------------------------------------
def _build_pages(tmp: Path, pages: dict[str, str]) -> subprocess.CompletedProcess:
    """The project's mkdocs.yml (strict, its link validation, mkdocstrings as configured)
    on ``pages`` alone: no hooks, no tutorials, the site and pages in ``tmp``."""
    import yaml

    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    for key in ("hooks", "exclude_docs"):
        cfg.pop(key, None)
    docs = tmp / "docs"
    docs.mkdir(parents=True)
    for name, text in pages.items():
        (docs / name).write_text(text, encoding="utf-8")
    cfg.update(docs_dir=str(docs), site_dir=str(tmp / "site"), nav=list(pages))
    (handlers,) = [p["mkdocstrings"]["handlers"] for p in cfg["plugins"]
                   if isinstance(p, dict) and "mkdocstrings" in p]  # fmt: skip
    handlers["python"]["paths"] = [str(ROOT / "src")]
    (tmp / "mkdocs.yml").write_text(yaml.safe_dump(cfg), encoding="utf-8")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(tmp / "mkdocs.yml")], capture_output=True, text=True,
                          env=env, timeout=300)  # fmt: skip


@pytest.mark.slow
def test_a_broken_link_or_reference_fails_the_strict_build(tmp_path):
    """Issue 36's acceptance: with the project's configuration a link to a missing page,
    a missing anchor, an unknown cross-reference and an unknown ``:::`` target each fail
    the build, named in its output; the same pages without the breaks build."""
    pytest.importorskip("mkdocstrings")
    good = {"index.md": "# Home\n\nSee [the other page](other.md#a-section) and "
                        "[`pvfc.simulate`][pvfc.simulate].\n",
            "other.md": "# Other\n\n## A section\n\n::: pvfc.simulate\n"}  # fmt: skip
    ok = _build_pages(tmp_path / "good", good)
    assert ok.returncode == 0, ok.stderr[-3000:]
    links = {**good, "index.md": good["index.md"] + "[gone](no-such-page.md), "
             "[no anchor](other.md#no-such-anchor), [`pvfc.no_such`][pvfc.no_such]\n"}
    bad = _build_pages(tmp_path / "links", links)
    said = bad.stdout + bad.stderr
    assert bad.returncode != 0 and "Aborted with 3 warnings in strict mode" in said, said[-3000:]
    for what in ("'no-such-page.md'", "'#no-such-anchor'", "'pvfc.no_such'"):
        assert what in said, (what, said[-3000:])
    missing = {**good, "other.md": good["other.md"] + "\n::: pvfc.no_such_function\n"}
    ref = _build_pages(tmp_path / "ref", missing)
    assert ref.returncode != 0 and "pvfc.no_such_function" in ref.stderr, ref.stderr[-3000:]
