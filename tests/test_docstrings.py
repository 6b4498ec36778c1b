"""Numpydoc on every public function, method and class (as python-control's
``docstrings_test.py`` does): a docstring, and every parameter in its ``Parameters``
section. The sources are read with :mod:`ast` (no import, no JAX), so this is fast.

Rules, for each module of ``src/pvfc`` whose path has no part starting with ``_``
(``__init__.py`` counts as public):

* every public function, class and method (name not starting with ``_``) of a public
  class, and ``__init__``, has a docstring (``__init__`` may rely on its class's);
* every parameter except ``self``/``cls`` is listed in a ``Parameters`` (or ``Other
  Parameters``) section: ``name : type`` or ``name`` at the section's indentation, or in
  a group ``Kp, Kd : float``; ``*args``/``**kwargs`` as ``*args``/``**kwargs`` or bare;
* ``__init__``'s parameters may be in the class docstring instead (numpydoc allows it);
* the fields of ``NamedTuple``, dataclass and pydantic classes are listed under
  ``Attributes`` (or ``Parameters``) of the class docstring.

Every failure is reported at once, as ``file:line: what``.
"""

from __future__ import annotations

import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "pvfc"

#: files not checked, each with its reason (paths relative to src/pvfc)
EXCLUDED_FILES: dict[str, str] = {}

#: Typer command functions (decorated ``@app.command``/``@app.callback``) need a
#: docstring (Typer's help text) but no Parameters section: their parameters are documented
#: by the ``help=`` of their ``typer.Option``/``typer.Argument`` (checked below).
TYPER_DECORATORS = {"command", "callback"}

#: classes whose methods may document their parameters in the class docstring: the
#: protocol stubs of pvfc/parts.py (one contract, its shared arguments described once).
PROTOCOL_BASES = {"Protocol"}

#: classes whose fields are documented under Attributes (numpydoc's form for records):
#: NamedTuples, dataclasses (also pvfc.params.pytree_dataclass) and pydantic models.
RECORD_BASES = {"NamedTuple", "BaseModel", "Model"}
RECORD_DECORATORS = {"dataclass", "pytree_dataclass"}

#: decorators whose functions are skipped: a property setter/deleter is documented by
#: its getter, and typing.overload stubs by the implementation.
SKIP_DECORATORS = {"setter", "deleter", "overload"}

#: a method that says it implements a contract of pvfc/parts.py (``Implements
#: :meth:`pvfc.parts.Controller.step```) has its parameters documented there, as numpydoc
#: docstring inheritance has it; the contract's method must exist (checked below)
IMPLEMENTS = re.compile(r":meth:`pvfc\.parts\.(\w+)\.(\w+)`")

PARAM_SECTIONS = ("Parameters", "Other Parameters")
FIELD_SECTIONS = ("Attributes", "Parameters")

_ENTRY = re.compile(r"^(\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)*)\s*(?::|$)")


def sections(doc: str | None) -> dict[str, list[str]]:
    """Numpydoc sections of a docstring: title → its lines (a title underlined by dashes)."""
    out: dict[str, list[str]] = {}
    if not doc:
        return out
    lines = doc.expandtabs().splitlines()
    current = None
    i = 0
    while i < len(lines):
        title = lines[i].strip()
        under = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if title and len(under) >= 3 and set(under) == {"-"}:
            current = title
            out.setdefault(current, [])
            i += 2
            continue
        if current is not None:
            out[current].append(lines[i])
        i += 1
    return out


def documented(doc: str | None, titles=PARAM_SECTIONS) -> set[str]:
    """Names listed in the given sections: entries at the section's own indentation."""
    names: set[str] = set()
    secs = sections(doc)
    for title in titles:
        body = [ln for ln in secs.get(title, []) if ln.strip()]
        if not body:
            continue
        base = min(len(ln) - len(ln.lstrip()) for ln in body)
        for ln in body:
            if len(ln) - len(ln.lstrip()) != base:
                continue
            m = _ENTRY.match(ln.strip())
            if m:
                names.update(n.strip().lstrip("*") for n in m.group(1).split(","))
    return names


def _decorator_names(node) -> set[str]:
    names = set()
    for d in node.decorator_list:
        d = d.func if isinstance(d, ast.Call) else d
        if isinstance(d, ast.Attribute):
            names.add(d.attr)
        elif isinstance(d, ast.Name):
            names.add(d.id)
    return names


def _base_names(node: ast.ClassDef) -> set[str]:
    names = set()
    for b in node.bases:
        b = b.value if isinstance(b, ast.Subscript) else b
        if isinstance(b, ast.Attribute):
            names.add(b.attr)
        elif isinstance(b, ast.Name):
            names.add(b.id)
    return names


def _parameters(fn, method: bool) -> list[str]:
    a = fn.args
    positional = [x.arg for x in a.posonlyargs + a.args]
    if method and "staticmethod" not in _decorator_names(fn) and positional:
        positional = positional[1:]  # self / cls
    names = positional + [x.arg for x in a.kwonlyargs]
    names += [x.arg for x in (a.vararg, a.kwarg) if x is not None]
    return names


def _fields(cls: ast.ClassDef) -> list[str]:
    out = []
    for s in cls.body:
        if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name):
            if "ClassVar" in ast.unparse(s.annotation):
                continue
            out.append(s.target.id)
    return out


def _body(nodes):
    """Definitions at this level, also inside ``if``/``try`` blocks."""
    for s in nodes:
        if isinstance(s, ast.If | ast.Try):
            yield from _body(s.body + s.orelse + getattr(s, "finalbody", []))
            for h in getattr(s, "handlers", []):
                yield from _body(h.body)
        else:
            yield s


def check_source(source: str, filename: str = "<source>") -> list[str]:
    """Every missing docstring and undocumented parameter in one module's source."""
    errors: list[str] = []
    records: set[str] = set()

    def err(node, what):
        errors.append(f"{filename}:{node.lineno}: {what}")

    def function(fn, qual, cls=None, cls_doc=None, protocol=False):
        decos = _decorator_names(fn)
        if decos & SKIP_DECORATORS:
            return
        doc = ast.get_docstring(fn)
        init = fn.name == "__init__"
        if doc is None and not (init and cls_doc):
            err(fn, f"{qual}: no docstring")
        params = _parameters(fn, method=cls is not None)
        if not params or (cls is None and decos & TYPER_DECORATORS):
            return
        have = documented(doc)
        if init or protocol:
            have |= documented(cls_doc)
        m = IMPLEMENTS.search(doc or "")
        if cls is not None and m and m.group(2) == fn.name:
            if fn.name not in _contract_methods().get(m.group(1), set()):
                err(fn, f"{qual}: implements pvfc.parts.{m.group(1)}.{m.group(2)}, which does not exist")
            return
        missing = [p for p in params if p not in have]
        if missing:
            err(fn, f"{qual}: parameter(s) not in Parameters: {', '.join(missing)}")

    def klass(c, qual):
        doc = ast.get_docstring(c)
        if doc is None:
            err(c, f"{qual}: no docstring")
        bases = _base_names(c)
        protocol = bool(bases & PROTOCOL_BASES)
        if bases & (RECORD_BASES | records) or _decorator_names(c) & RECORD_DECORATORS:
            records.add(c.name)
            have = documented(doc, FIELD_SECTIONS)
            missing = [f for f in _fields(c) if f not in have]
            if missing:
                err(c, f"{qual}: field(s) not in Attributes: {', '.join(missing)}")
        for s in _body(c.body):
            if isinstance(s, ast.FunctionDef | ast.AsyncFunctionDef):
                if not s.name.startswith("_") or s.name == "__init__":
                    function(s, f"{qual}.{s.name}", c, doc, protocol)
            elif isinstance(s, ast.ClassDef) and not s.name.startswith("_"):
                klass(s, f"{qual}.{s.name}")

    tree = ast.parse(source, filename)
    for s in _body(tree.body):
        if isinstance(s, ast.FunctionDef | ast.AsyncFunctionDef):
            if not s.name.startswith("_"):
                function(s, s.name)
        elif isinstance(s, ast.ClassDef):
            if not s.name.startswith("_"):
                klass(s, s.name)
            elif _base_names(s) & (RECORD_BASES | records):
                records.add(s.name)  # private base of public records (schema's bases)
    return errors


def _contract_methods() -> dict[str, set[str]]:
    """The methods of each protocol class of pvfc/parts.py."""
    tree = ast.parse((SRC / "parts.py").read_text(encoding="utf-8"))
    return {
        c.name: {f.name for f in c.body if isinstance(f, ast.FunctionDef)}
        for c in tree.body
        if isinstance(c, ast.ClassDef)
    }


def typer_help_errors(source: str, filename: str = "<source>") -> list[str]:
    """Every ``typer.Option``/``typer.Argument`` without a non-empty ``help=``."""
    errors = []
    for node in ast.walk(ast.parse(source, filename)):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
        owner = getattr(f.value, "id", None) if isinstance(f, ast.Attribute) else "typer"
        if owner != "typer" or name not in ("Option", "Argument"):
            continue
        help_ = next((k.value for k in node.keywords if k.arg == "help"), None)
        empty = help_ is None or (
            isinstance(help_, ast.Constant) and not str(help_.value or "").strip()
        )
        if empty:
            errors.append(f"{filename}:{node.lineno}: typer.{name} without help=")
    return errors


def public_modules():
    for f in sorted(SRC.rglob("*.py")):
        rel = f.relative_to(SRC)
        if any(p.startswith("_") and p != "__init__.py" for p in rel.parts):
            continue
        yield rel.as_posix(), f


def test_every_public_item_documented():
    errors = []
    for rel, f in public_modules():
        if rel in EXCLUDED_FILES:
            continue
        errors += check_source(f.read_text(encoding="utf-8"), f"src/pvfc/{rel}")
    assert not errors, f"{len(errors)} undocumented item(s):\n" + "\n".join(errors)


def test_exclusions_exist():
    for rel in EXCLUDED_FILES:
        assert (SRC / rel).is_file(), f"stale exclusion: src/pvfc/{rel}"


def test_typer_options_have_help():
    if "cli.py" in EXCLUDED_FILES:
        pytest.skip(f"src/pvfc/cli.py: {EXCLUDED_FILES['cli.py']}")
    errors = typer_help_errors((SRC / "cli.py").read_text(encoding="utf-8"), "src/pvfc/cli.py")
    assert not errors, "\n".join(errors)


# -- the checker can fail -----------------------------------------------------------
BAD = '''
def undocumented(a, b):
    pass

def partly(x, *args, Kp, Kd, **kwargs):
    """Half the parameters.

    Parameters
    ----------
    x : float
        The ``Kp`` gain is mentioned here but not listed.
    *args
        Extra.
    """

class Plain:
    """A class."""

    def __init__(self, a):
        pass

    def method(self, q):
        """A method without its Parameters."""

    def _private(self, z):
        pass

class Record(NamedTuple):
    """A record.

    Attributes
    ----------
    q : (n,) coordinates
    """

    q: int
    v: int
'''

GOOD = '''
def grouped(x, Kp, Kd, *args, **kwargs):
    """Grouped names.

    Parameters
    ----------
    x : (N, 2) array
        Positions (m).
    Kp, Kd : float
        Gains.
    *args, **kwargs
        Passed on.

    Returns
    -------
    y : float
    """

def _private(z):
    pass

class Init:
    """A class whose __init__ is documented here.

    Parameters
    ----------
    a
        Anything.
    """

    def __init__(self, a):
        pass

    @property
    def value(self):
        """The value."""

    @value.setter
    def value(self, v):
        pass

    @staticmethod
    def static(q):
        """Static.

        Parameters
        ----------
        q : float
        """

class Spec(Model):
    """Fields.

    Attributes
    ----------
    a, b : float
    """

    kind: ClassVar[str] = "spec"
    a: float
    b: float

@app.command()
def cmd(name: str = typer.Option("x", help="A name.")):
    """A Typer command: its help= documents its parameters."""
'''


def test_checker_fails_on_undocumented():
    errors = check_source(BAD, "bad.py")
    text = "\n".join(errors)
    assert "bad.py:2: undocumented: no docstring" in text
    assert "bad.py:2: undocumented: parameter(s) not in Parameters: a, b" in text
    assert "bad.py:5: partly: parameter(s) not in Parameters: Kp, Kd, kwargs" in text
    assert "bad.py:19: Plain.__init__: parameter(s) not in Parameters: a" in text
    assert "Plain.method: parameter(s) not in Parameters: q" in text
    assert "Record: field(s) not in Attributes: v" in text
    assert "_private" not in text
    assert len(errors) == 6, text


def test_checker_passes_documented():
    assert check_source(GOOD, "good.py") == []


def test_typer_checker_fails_without_help():
    src = (
        'a = typer.Option("--out", "-o")\nb = typer.Argument(help="")\nc = typer.Option(help="x")\n'
    )
    assert typer_help_errors(src, "cli.py") == [
        "cli.py:1: typer.Option without help=",
        "cli.py:2: typer.Argument without help=",
    ]
