"""MkDocs hook: the API reference's page of every module no other reference page names.

The pages in docs/reference/ render the public subpackages (``::: pvfc.fields``: the
package and its ``__all__``) and the modules of the packages without an ``__all__``.
A module added to pvfc later would be missing from them; this hook finds every module
of ``src/pvfc`` (by its files, without importing it) that neither a page nor a package
rendered whole covers and renders it on ``reference/other.md``, so that the reference
always names every module (``tests/test_docs.py`` checks the same with
:func:`uncovered`).
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.structure.files import File, Files

HERE = Path(__file__).resolve().parent
REFERENCE = HERE.parent / "reference"
PACKAGE = HERE.parent.parent / "src" / "pvfc"


def modules() -> list[str]:
    """Every public module and package of pvfc, by its files."""
    names = []
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = p.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(x.startswith("_") for x in parts):
            continue
        names.append(".".join(parts))
    return names


def targets(text: str) -> set[str]:
    """The ``::: name`` targets of reference pages' text."""
    return set(re.findall(r"^::: (\S+)", text, re.M))


def covered(name: str, named: set[str]) -> bool:
    """A module is covered when it, or a subpackage of pvfc above it, is rendered."""
    parts = name.split(".")
    return any(".".join(parts[:k]) in named for k in range(2, len(parts) + 1))


def uncovered(static_text: str) -> list[str]:
    """The modules the static pages do not cover (what ``reference/other.md`` renders)."""
    named = targets(static_text)
    return [m for m in modules() if m != "pvfc" and not covered(m, named)]


def on_files(files: Files, config) -> Files:
    """Add ``reference/other.md``."""
    static = "\n".join(p.read_text(encoding="utf-8") for p in sorted(REFERENCE.glob("*.md")))
    rest = uncovered(static)
    lines = ["# Other modules", "",
             "Modules that no other page of the reference renders (found by "
             "`docs/hooks/reference.py` when the site was built)."]
    lines += [f"\n::: {m}" for m in rest] if rest else ["", "None at this build."]
    files.append(File.generated(config, "reference/other.md", content="\n".join(lines) + "\n"))
    return files
