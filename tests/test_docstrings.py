"""Every public function, class and method of mbwpipe has a numpydoc docstring.

In the style of python-control's ``control/tests/docstrings_test.py``: walk
every module of the package (pkgutil), take what is public (no leading
``_``) and defined in the module itself (``obj.__module__`` is the module's
name), and check that

- it has a docstring of its own (the signature dataclasses make up for a
  class without one does not count);
- if it takes parameters (beyond ``self``/``cls``), its ``Parameters``
  section names each of them (``a, b : float`` documents both; ``*args`` and
  ``**kwargs`` may be written with or without their stars); a class
  documents its constructor's parameters (a dataclass its fields) under
  ``Parameters`` or ``Attributes``;
- a function's ``Parameters`` section names no parameter it does not have.

Methods are those defined in the class body (functions, static and class
methods, properties, cached properties); inherited ones are checked where
they are defined.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import pkgutil
import re

import pytest

import mbwpipe

MODULES = sorted([mbwpipe.__name__] + [m.name for m in pkgutil.walk_packages(mbwpipe.__path__, prefix="mbwpipe.")])

# (module, name) pairs that still fail and belong to modules another developer
# is changing now.  Document them and delete their lines: the test below
# fails for an entry that passes, so the list can only shrink.  Do not add
# to it.
ALLOWED = {
    # mbwpipe/cli.py (typer shows a command's docstring as its --help text)
    ("mbwpipe.cli", "blind"),
    ("mbwpipe.cli", "characterize"),
    ("mbwpipe.cli", "compensate"),
    ("mbwpipe.cli", "diagnose"),
    ("mbwpipe.cli", "evaluate"),
    ("mbwpipe.cli", "identify"),
    ("mbwpipe.cli", "ingest"),
    ("mbwpipe.cli", "main"),
    ("mbwpipe.cli", "scenario"),
    ("mbwpipe.cli", "view"),
    # mbwpipe/diagnose.py
    ("mbwpipe.diagnose", "Diagnosis"),
    ("mbwpipe.diagnose", "diagnose"),
    ("mbwpipe.diagnose", "noise_floor"),
}

PARAMETER_SECTIONS = ("Parameters", "Other Parameters")
_SECTION = re.compile(r"^([A-Z][A-Za-z ]*[a-z])\n-{3,}[ \t]*$", re.M)
_NAMES = re.compile(r"^(\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)*)(?:\s+:(?:\s.*)?)?$")


def _function(attr: object) -> object | None:
    """The function behind a class attribute, or None if it is no method."""
    if isinstance(attr, (staticmethod, classmethod)):
        return attr.__func__
    if isinstance(attr, property):
        return attr.fget
    if isinstance(attr, functools.cached_property):
        return attr.func
    return attr if _is_function(attr) else None


def _is_function(obj: object) -> bool:
    """A Python function, possibly wrapped (functools.wraps, numba's njit)."""
    return callable(obj) and inspect.isfunction(inspect.unwrap(getattr(obj, "py_func", obj)))


def public_members(module):
    """(name, object) of the public functions, classes and methods defined in ``module``."""
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isclass(obj):
            yield name, obj
            for attr_name, attr in vars(obj).items():
                func = None if attr_name.startswith("_") else _function(attr)
                if func is not None:
                    yield f"{name}.{attr_name}", func
        elif _is_function(obj):
            yield name, obj


def _own_doc(obj) -> str | None:
    if inspect.isclass(obj):
        doc = vars(obj).get("__doc__")
        if doc and dataclasses.is_dataclass(obj) and doc.startswith(f"{obj.__name__}("):
            return None  # the signature dataclasses write when the class has no docstring
        return doc
    return getattr(obj, "py_func", obj).__doc__


def sections(doc: str) -> dict[str, str]:
    """The numpydoc sections of a docstring: title -> body."""
    text = inspect.cleandoc(doc)
    heads = list(_SECTION.finditer(text))
    ends = [h.start() for h in heads[1:]] + [len(text)]
    return {h.group(1): text[h.end():end] for h, end in zip(heads, ends)}


def documented_names(body: str) -> tuple[set[str], list[str]]:
    """Names documented in a section body, and its unindented lines that are not ``name : type``."""
    names: set[str] = set()
    bad = []
    for line in body.splitlines():
        if not line.strip() or line[0].isspace():
            continue
        m = _NAMES.match(line.rstrip())
        if m is None:
            bad.append(line)
            continue
        names |= {n.strip().lstrip("*") for n in m.group(1).split(",")}
    return names, bad


def _signature_names(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [n for n in sig.parameters if n not in ("self", "cls") and not n.startswith("_")]


def _has_var_keyword(func) -> bool:
    try:
        return any(p.kind is p.VAR_KEYWORD for p in inspect.signature(func).parameters.values())
    except (TypeError, ValueError):
        return False


def _class_parameters(cls) -> list[str]:
    if dataclasses.is_dataclass(cls):
        return [f.name for f in dataclasses.fields(cls) if f.init]
    if getattr(cls, "_is_protocol", False) or "__init__" not in vars(cls):
        return []
    return _signature_names(cls.__init__)


def problems(obj) -> list[str]:
    """What is wrong with the docstring of ``obj`` (empty: nothing)."""
    doc = _own_doc(obj)
    if not doc or not doc.strip():
        return ["no docstring"]
    out = []
    secs = sections(doc)
    if inspect.isclass(obj):
        wanted = _class_parameters(obj)
        allowed_sections = PARAMETER_SECTIONS + ("Attributes",)
        init_doc = vars(obj).get("__init__").__doc__ if "__init__" in vars(obj) else None
        if init_doc:  # the constructor may be documented in __init__ instead
            secs = {**{f"__init__ {k}": v for k, v in sections(init_doc).items()}, **secs}
            allowed_sections += tuple(f"__init__ {s}" for s in PARAMETER_SECTIONS)
    else:
        wanted = _signature_names(obj)
        allowed_sections = PARAMETER_SECTIONS
    documented: set[str] = set()
    for title in allowed_sections:
        if title in secs:
            names, bad = documented_names(secs[title])
            documented |= names
            out += [f"{title}: not a 'name : type' line: {line!r}" for line in bad]
    if wanted and not any(t in secs for t in PARAMETER_SECTIONS + ("Attributes",)) and not documented:
        out.append(f"no Parameters section (parameters: {', '.join(wanted)})")
    else:
        missing = [n for n in wanted if n not in documented]
        if missing:
            out.append(f"parameters not documented: {', '.join(missing)}")
    if not inspect.isclass(obj) and not _has_var_keyword(obj):
        stale = sorted(documented - set(wanted) - {"self", "cls"})
        if stale:
            out.append(f"documents parameters it does not have: {', '.join(stale)}")
    return out


def _report(module_name: str) -> dict[str, list[str]]:
    module = importlib.import_module(module_name)
    return {name: p for name, obj in public_members(module) if (p := problems(obj))}


@pytest.mark.parametrize("module_name", MODULES)
def test_docstrings(module_name):
    found = {name: p for name, p in _report(module_name).items() if (module_name, name) not in ALLOWED}
    assert not found, f"{module_name}: " + "; ".join(f"{name}: {', '.join(p)}" for name, p in sorted(found.items()))


def test_allow_list_only_holds_what_still_fails():
    reports = {m: _report(m) for m in MODULES}
    members = {m: dict(public_members(importlib.import_module(m))) for m in MODULES}
    unknown = sorted(e for e in ALLOWED if e[0] not in members or e[1] not in members[e[0]])
    assert not unknown, f"allow-listed names that do not exist (remove them): {unknown}"
    passing = sorted(e for e in ALLOWED if e[1] not in reports[e[0]])
    assert not passing, f"documented now, remove from ALLOWED in tests/test_docstrings.py: {passing}"


def test_the_checker_sees_what_is_missing():
    def undocumented(a, b):
        pass

    def partly(a, b, *args, c=1, **kwargs):
        """Summary.

        Parameters
        ----------
        a, *args : int
            Documented together.
        c: int
            Missing the space before the colon.
        **kwargs
            Passed on.
        """

    def stale(a):
        """Summary.

        Parameters
        ----------
        a : int
        b : int
        """

    @dataclasses.dataclass
    class Fields:
        x: int
        y: int = 0

    assert problems(undocumented) == ["no docstring"]
    assert problems(partly) == ["Parameters: not a 'name : type' line: 'c: int'", "parameters not documented: b, c"]
    assert problems(stale) == ["documents parameters it does not have: b"]
    assert problems(Fields) == ["no docstring"]
    Fields.__doc__ = "Summary.\n\nAttributes\n----------\nx : int\n"
    assert problems(Fields) == ["parameters not documented: y"]


def test_the_walk_finds_methods_and_properties():
    import types

    module = types.ModuleType("fake")

    class Thing:
        """Summary."""

        def run(self, t):
            pass

        @property
        def size(self):
            pass

        def _private(self):
            pass

    def imported():
        pass

    Thing.__module__ = "fake"
    module.Thing = Thing
    module.imported = imported  # defined elsewhere (its __module__ is this test's): not checked
    found = {name: problems(obj) for name, obj in public_members(module)}
    assert found == {"Thing": [], "Thing.run": ["no docstring"], "Thing.size": ["no docstring"]}
