"""The package's import graph and its layers (STYLE.md, "The shape"), read from the source.

The graph counts every import statement of a module wherever it stands: at module level, inside a
function or a method, under ``if TYPE_CHECKING:`` (``ast.walk`` over the whole tree, not only the
module's body).  A function-level import is still a dependency, only a later one; an import for the
type checker is one that mypy follows.  What an import statement is an import of:

- ``import mbwpipe.formats.params`` and ``from .formats.params import read_params_file``: the module
  ``mbwpipe.formats.params``.  The parent packages Python initialises on the way (``mbwpipe``,
  ``mbwpipe.formats``) are not counted: the package's ``__init__`` loads its public names lazily and
  imports nothing at run time beyond ``_version``.
- ``from . import _stream`` and ``from .. import _kernels, _stream as S``: each name that is a
  submodule is an import of that submodule, not of the package's ``__init__``.
- ``from mbwpipe import load_params`` and ``from . import load_params`` (a name that is not a
  submodule) and ``import mbwpipe``: an import of the package, its ``__init__``, which itself imports
  ``formats.params``, ``formats.recording`` and ``model`` (for the type checker).
- Imports inside strings (the sources the kernel generator writes) are not statements of the package.

On that graph: no circle; each import goes to a module of the same layer or a lower one (:data:`LAYERS`,
the one table of layers); no format imports a stage; the reports import no stage; nothing imports
``cli`` but ``__main__``; ``_choices`` imports nothing of the package; only ``cli`` imports typer, and the
model and numerics import no file, viewer or plotting library.
"""

from __future__ import annotations

import ast
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mbwpipe"

#: The layers, top to bottom (STYLE.md: cli -> stages -> file formats, rig and signals -> model and numerics,
#: and beneath them the small modules every layer uses).  Names are relative to ``mbwpipe``; ``""`` is the
#: package itself (its ``__init__``), ``NAME.*`` a subpackage with all its modules.  Placements worth a note:
#:
#: - the package's ``__init__`` is at the top with ``cli``: it re-exports names of the formats and the model
#:   for users, and no module of the package imports those names through it;
#: - ``__main__`` (``python -m mbwpipe``) is at the top with ``cli``, the one module that imports it;
#: - ``streaming`` (the compensator's engine as a stream) is a stage beside ``compensate``, which drives it;
#:   ``_compensator`` holds what the two share (the settings, the inverse gain, the limits);
#: - ``figures`` is a stage-layer module like ``reports``, whose pictures it draws; the two render result
#:   documents and import no stage (:data:`RENDERERS`);
#: - ``augmented`` (the core plus the rig's effects) sits with ``effects`` and ``formats.rig``, which it
#:   builds on; ``paths``, ``protocols`` and ``references`` are the signals;
#: - ``_stable_inverse`` (the stable inversion of the linear dynamics, for the compensator of a cascade model)
#:   is numerics beside ``_preview``, the inversion of the diagnosed modes;
#: - ``_scoring`` (the blind check's score, from its trials) is numerics, so that the blind-check file can
#:   re-score an older version's trials without a stage;
#: - ``_io`` (atomic writes, JSON, hashes) and ``_backend`` (where a campaign's tasks run) are at the bottom:
#:   no numerics, and formats and stages use them.
LAYERS: dict[str, tuple[str, ...]] = {
    "top": ("", "cli", "__main__"),
    "stages": ("identify", "compensate", "_compensator", "streaming", "evaluate", "diagnose.*", "view", "reports",
               "figures", "characterize", "ingest", "scenario", "blind", "sweep", "predict"),
    "formats, rig and signals": ("formats.*", "rig", "effects", "augmented", "paths", "protocols", "references"),
    "model and numerics": ("model", "dynamics", "_kernels", "_stream", "_jit", "_lsq", "_filters", "_preview",
                           "_stable_inverse", "_scoring", "_frequency", "_periods", "_dynfit"),
    "bottom": ("_choices", "_effect_names", "_public", "_version", "errors", "_arrays", "_io", "_progress", "_threads",
               "_backend"),
}
RENDERERS = ("mbwpipe.reports", "mbwpipe.figures")
# what only the command line knows, and what the model and numerics never load
UI_ONLY = ("typer", "click")
NOT_IN_NUMERICS = ("typer", "click", "mcap", "rerun", "rich", "matplotlib", "pandas")


def _module_name(path: Path, package: Path) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@dataclass(frozen=True)
class Import:
    """One import of a module of the package by another: where it stands and what it imports."""

    source: str
    target: str
    line: int

    def __str__(self) -> str:
        return f"{self.source}:{self.line} imports {self.target}"


def _parse(package: Path) -> dict[str, tuple[Path, ast.Module]]:
    return {_module_name(p, package): (p, ast.parse(p.read_text(encoding="utf-8"))) for p in sorted(package.rglob("*.py"))}


def imports(package: Path = PACKAGE) -> list[Import]:
    """Every import statement of every module of ``package`` that imports one of its modules (module docstring)."""
    modules = _parse(package)
    out: list[Import] = []
    for name, (path, tree) in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = here.split(".")
                    if node.level > len(parts):
                        continue
                    base = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in modules else base)
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    parts = alias.name.split(".")
                    found = [".".join(parts[:i]) for i in range(len(parts), 0, -1) if ".".join(parts[:i]) in modules]
                    targets += found[:1]
            out += [Import(name, t, node.lineno) for t in dict.fromkeys(targets) if t in modules and t != name]
    return out


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """Per module of the package, the package's modules it imports anywhere in its source."""
    graph: dict[str, set[str]] = {m: set() for m in _parse(package)}
    for imp in imports(package):
        graph[imp.source].add(imp.target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles found by a depth-first search (each as the modules along it)."""
    state: dict[str, int] = {}
    found: list[list[str]] = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                found.append(path[path.index(n):] + [n])
            elif n not in state:
                visit(n, path)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    return found


def layer_of(modules: set[str] | dict[str, set[str]]) -> dict[str, int]:
    """Per module, its layer's rank in :data:`LAYERS` (0: the top); every module must have exactly one."""
    rank: dict[str, int] = {}
    for r, entries in enumerate(LAYERS.values()):
        for entry in entries:
            full = "mbwpipe" + (f".{entry}" if entry else "")
            if full.endswith(".*"):
                matched = {m for m in modules if m == full[:-2] or m.startswith(full[:-1])}
            else:
                matched = {full} & set(modules)
            assert matched, f"LAYERS names {entry!r}, which is no module of the package"
            for m in matched:
                assert m not in rank, f"{m} is in two layers"
                rank[m] = r
    missing = sorted(set(modules) - set(rank))
    assert not missing, f"modules without a layer in LAYERS: {missing}"
    return rank


def _write_package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / "pkg" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return root / "pkg"


def test_the_checker_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_checker_finds_a_circle_through_a_function(tmp_path):
    pkg = _write_package(tmp_path, {
        "__init__.py": "",
        "a.py": "from .b import f\n",
        "b.py": "def f():\n    from .a import g\n    return g\n",
        "c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .d import D\n",
        "d.py": "class D:\n    def m(self):\n        from pkg import c\n        return c\n",
    })
    assert sorted(cycles(import_graph(pkg))) == [["pkg.a", "pkg.b", "pkg.a"], ["pkg.c", "pkg.d", "pkg.c"]]


def test_what_an_import_statement_imports(tmp_path):
    pkg = _write_package(tmp_path, {
        "__init__.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .sub.low import thing\n",
        "sub/__init__.py": "",
        "sub/low.py": "import os\nthing = 1\n",
        "user.py": "from . import alone\nfrom .sub import low as L\nimport pkg.sub.low\n",
        "alone.py": "",
        "front.py": "from pkg import thing\n",
        "deep.py": "def f():\n    from . import thing, alone\n",
    })
    graph = import_graph(pkg)
    assert graph["pkg"] == {"pkg.sub.low"}  # under TYPE_CHECKING
    assert graph["pkg.user"] == {"pkg.alone", "pkg.sub.low"}  # submodules named in `from . import`, not the package
    assert graph["pkg.front"] == {"pkg"}  # a name that is not a submodule: the package's __init__
    assert graph["pkg.deep"] == {"pkg", "pkg.alone"}  # inside a function: both kinds in one statement
    assert graph["pkg.sub.low"] == graph["pkg.alone"] == graph["pkg.sub"] == set()  # os is not of the package


def test_no_import_circle():
    graph = import_graph()
    found = cycles(graph)
    assert found == [], "\n".join(" -> ".join(c) for c in found)
    assert "mbwpipe._version" in graph["mbwpipe.formats.params"]  # the graph sees relative imports
    assert "mbwpipe.formats.params" in graph["mbwpipe.cli"]  # and imports inside functions
    assert "mbwpipe.model" in graph["mbwpipe"]  # and those under TYPE_CHECKING
    assert "mbwpipe._stream" in graph["mbwpipe.formats.csource"]  # and submodules taken by `from .. import`


def test_each_module_has_one_layer():
    layer_of(import_graph())


def test_imports_go_to_the_same_layer_or_below():
    graph = import_graph()
    rank = layer_of(graph)
    names = list(LAYERS)
    upward = [f"{imp} ({names[rank[imp.source]]} -> {names[rank[imp.target]]})" for imp in imports()
              if rank[imp.target] < rank[imp.source]]
    assert upward == [], "\n".join(upward)


def test_no_format_imports_a_stage():
    rank = layer_of(import_graph())
    stage = list(LAYERS).index("stages")
    bad = [str(imp) for imp in imports() if imp.source.startswith("mbwpipe.formats") and rank[imp.target] <= stage]
    assert bad == [], "\n".join(bad)


def test_reports_import_no_stage():
    # the reports render result documents (formats); figures, their pictures, is the one stage-layer module they use
    rank = layer_of(import_graph())
    stage = list(LAYERS).index("stages")
    bad = [str(imp) for imp in imports() if imp.source in RENDERERS and rank[imp.target] <= stage
           and imp.target not in RENDERERS]
    assert bad == [], "\n".join(bad)


def test_nothing_imports_cli():
    # but ``__main__``, the entry point of ``python -m mbwpipe``, as the ``mbwpipe`` script is
    assert [str(imp) for imp in imports() if imp.target == "mbwpipe.cli" and imp.source != "mbwpipe.__main__"] == []


def test_choices_import_nothing_of_the_package():
    assert import_graph()["mbwpipe._choices"] == set()
    assert layer_of(import_graph())["mbwpipe._choices"] == len(LAYERS) - 1


def _external(tree: ast.Module) -> set[str]:
    """The top-level names of the packages outside mbwpipe a module imports anywhere."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out - {"mbwpipe"}


def test_only_cli_knows_typer_and_numerics_no_file_or_viewer_library():
    modules = _parse(PACKAGE)
    rank = layer_of(set(modules))
    numerics = list(LAYERS).index("model and numerics")
    ui = {m: sorted(_external(tree) & set(UI_ONLY)) for m, (_, tree) in modules.items() if m != "mbwpipe.cli"}
    assert {m: v for m, v in ui.items() if v} == {}
    heavy = {m: sorted(_external(tree) & set(NOT_IN_NUMERICS)) for m, (_, tree) in modules.items()
             if rank[m] == numerics}
    assert {m: v for m, v in heavy.items() if v} == {}


_HEAVY = ("numpy", "numba", "scipy", "pandas", "mcap", "rerun", "pydantic", "rich", "matplotlib", "threadpoolctl")


def _loaded_after(code: str) -> set[str]:
    """The heavy top-level packages a fresh interpreter has loaded after running ``code``."""
    import subprocess
    import sys

    probe = f"{code}\nimport sys\nprint('\\nloaded:', *sorted({{m.split('.')[0] for m in sys.modules}}))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    return set(out.rpartition("\nloaded:")[2].split()) & set(_HEAVY)


def test_help_loads_no_numerics():
    # `mbwpipe --help` and `mbwpipe COMMAND --help` answer in under 0.3 s: numba alone costs 136 ms, typer's
    # pydantic validators and rich's help formatter 0.3-0.6 s, and none of them is needed to print the help
    assert _loaded_after("import mbwpipe") == set()
    run = ("import sys\nfrom mbwpipe.cli import app\nsys.argv = ['mbwpipe'{}]\n"
           "try:\n    app()\nexcept SystemExit as e:\n    assert e.code == 0, e.code")
    assert _loaded_after(run.format(", '--help'")) == set()
    import typer

    from mbwpipe.cli import app

    commands = sorted(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert {"characterize", "identify", "compensate", "evaluate", "diagnose", "blind", "sweep", "view", "predict"} <= set(commands)
    for command in commands:
        assert _loaded_after(run.format(f", '{command}', '--help'")) == set(), command
    as_module = "import runpy, sys\nsys.argv = ['mbwpipe', '--help']\ntry:\n    runpy.run_module('mbwpipe', run_name='__main__')\nexcept SystemExit as e:\n    assert e.code == 0, e.code"
    assert _loaded_after(as_module) == set()  # python -m mbwpipe --help


def test_the_lazy_package_still_gives_its_names():
    import mbwpipe

    for name in mbwpipe.__all__:
        assert getattr(mbwpipe, name) is not None
    assert set(mbwpipe.__all__) <= set(dir(mbwpipe))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mbwpipe.nope  # noqa: B018


@pytest.mark.parametrize("module, name", [
    ("mbwpipe.compensate", "CompensateOptions"), ("mbwpipe.compensate", "Streaming"),
    ("mbwpipe.compensate", "inverse_gain"), ("mbwpipe.blind", "score"), ("mbwpipe.blind", "wilson_interval"),
    ("mbwpipe.evaluate", "PAPER_TABLE_I"), ("mbwpipe.scenario", "LIBRARY"), ("mbwpipe.scenario", "OPEN_SET"),
    ("mbwpipe.diagnose", "VERDICTS"), ("mbwpipe.diagnose", "CANDIDATES"), ("mbwpipe.streaming", "PASS1_TOL_V"),
])
def test_names_users_import_stay_where_they_were(module, name):
    import importlib

    assert getattr(importlib.import_module(module), name) is not None
