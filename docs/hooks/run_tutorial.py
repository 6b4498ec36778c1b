"""Run one jupytext percent script cell by cell and write its page (``page.md``) and figures.

``python run_tutorial.py SCRIPT OUT``: the code cells share one namespace, as in a
notebook; after each code cell what it printed goes below it and every open matplotlib
figure is saved into OUT (``NAME-CELL-K.png``) and closed. The page links the figures
relative to ``tutorials/NAME/`` (docs/hooks/tutorials.py adds them there).
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

import jupytext
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main(script: Path, out: Path) -> None:
    nb = jupytext.read(script, fmt="py:percent")
    name = script.stem
    namespace: dict = {"__name__": "__main__", "__file__": str(script)}
    parts: list[str] = []
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "markdown":
            parts.append(cell.source)
            continue
        if not cell.source.strip():
            continue
        parts.append(f"```python\n{cell.source}\n```")
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            exec(compile(cell.source, f"{script.name}, cell {k}", "exec"), namespace)
        printed = buffer.getvalue().rstrip()
        if printed:
            sys.stdout.write(printed + "\n")
            parts.append(f"```text\n{printed}\n```")
        for j, num in enumerate(plt.get_fignums()):
            png = f"{name}-{k}-{j}.png"
            plt.figure(num).savefig(out / png, dpi=90, bbox_inches="tight")
            parts.append(f"![{name}, figure of cell {k}]({name}/{png})")
        plt.close("all")
    source = f"[`docs/tutorials/{script.name}`]({script.name})"
    parts.append(f"---\n\nThis page was executed when the site was built, from {source}.")
    (out / "page.md").write_text("\n\n".join(parts) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve())
