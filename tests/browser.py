"""Debian's headless Chromium for the tests and benchmarks that open a page: the browser,
its flags, what a page holds at its load event (read from the DOM), a screenshot, and
the check that a screenshot is not blank. Used by tests/test_report.py,
tests/test_docs.py and benchmarks/report_open.py (which times the loads: load times
are measured there, not asserted in a test)."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

CHROMIUM = shutil.which("chromium")

#: headless, nothing fetched in the background, no first-run pages
BASE_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
#: and every host name unresolvable (an offline page may not reach anything)
OFFLINE_FLAGS = [*BASE_FLAGS, "--host-resolver-rules=MAP * ~NOTFOUND", "--hide-scrollbars"]

# before any other script: collect uncaught errors, rejected promises and console.error
_CATCH = (
    "<script>window.__errors=[];"
    "window.addEventListener('error',function(e){__errors.push(String(e.message))});"
    "window.addEventListener('unhandledrejection',function(e){__errors.push(String(e.reason))});"
    "(function(){var o=console.error;console.error=function(){"
    "__errors.push(Array.prototype.join.call(arguments,' '));o.apply(console,arguments)}})();"
    "</script>"
)
# at the load event: what the page holds, written into the DOM for --dump-dom
_PROBE = """<script>window.addEventListener('load', function(){
  var r = {errors: __errors, plots: {}, load_ms: performance.now(),
           resources: performance.getEntriesByType('resource').length};
  document.querySelectorAll('.js-plotly-plot').forEach(function(p){
    r.plots[p.id] = p.data.map(function(d, i){
      return [d.name, d.type || 'scatter', p.calcdata[i].length]; });
  });
  var t = document.querySelector('table.sortable');
  if (t) {
    r.rows = t.tBodies[0].rows.length;
    var th = t.tHead.rows[0].cells[0]; th.click(); th.click();
    r.first_after_sort = t.tBodies[0].rows[0].cells[0].textContent;
    r.commands = Array.prototype.map.call(t.querySelectorAll('code'),
                                          function(c){ return c.textContent; });
  }
  r.pwned = window.__pwned === 1;
  var el = document.createElement('pre'); el.id = 'pvfc-probe';
  el.textContent = JSON.stringify(r); document.body.appendChild(el);
});</script>"""


def chromium(args: list[str], tmp: Path, flags: list[str] = OFFLINE_FLAGS,
             timeout: float = 120) -> subprocess.CompletedProcess:  # fmt: skip
    """Run headless Chromium with a new profile under ``tmp``."""
    profile = tmp / f"profile-{time.monotonic_ns()}"
    profile.mkdir()
    return subprocess.run([CHROMIUM, *flags, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def probe(page: Path, tmp: Path) -> dict:
    """What the page holds at its load event (see ``_PROBE``): its errors, the requests it
    made, each plot's traces (name, type, points drawn), the sortable table's rows, and
    ``load_ms``, the load event's time after navigation started."""
    text = page.read_text(encoding="utf-8")
    head = '<meta charset="utf-8">'
    assert text.count(head) == 1 and text.count("</body>") == 1
    probed = tmp / f"probed-{page.name}"
    probed.write_text(text.replace(head, head + _CATCH).replace("</body>", _PROBE + "</body>"),
                      encoding="utf-8")  # fmt: skip
    p = chromium(["--dump-dom", probed.as_uri()], tmp)
    m = re.search(r'<pre id="pvfc-probe">(.*?)</pre>', p.stdout, re.S)
    assert m, f"no probe result; chromium said: {p.stderr[-2000:]}"
    return json.loads(html.unescape(m.group(1)))


def screenshot(page: str, png: Path, tmp: Path, size=(1280, 2600), budget_ms: int = 8000,
               flags: list[str] = OFFLINE_FLAGS, timeout: float = 120) -> np.ndarray:  # fmt: skip
    """A screenshot of the page (a path or URL) after ``budget_ms`` of virtual time, as an
    RGB array."""
    from PIL import Image

    uri = page.as_uri() if isinstance(page, Path) else page
    chromium([f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
              f"--screenshot={png}", uri], tmp, flags, timeout)  # fmt: skip
    assert png.is_file(), "chromium wrote no screenshot"
    return np.asarray(Image.open(png).convert("RGB"), dtype=float)


def assert_not_blank(img: np.ndarray) -> None:
    """Lines and text on a background: the picture is neither one colour nor noise."""
    grey = img.mean(axis=2)
    assert grey.std() > 10.0, grey.std()  # a blank or one-colour page: ~0
    # neither nothing nor everything differs from the page's most common colour
    colours, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    drawn = np.any(img != colours[np.argmax(counts)], axis=2).mean()
    assert 0.005 < drawn < 0.9, drawn
