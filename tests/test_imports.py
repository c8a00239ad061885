"""The package's import graph: no circle among the modules (issue 11), imports at module level read from the source."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mbwpipe"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """Per module of the package, the package's modules it imports at module level."""
    modules = {_module_name(p): p for p in package.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            targets: list[str] = []
            if isinstance(node, ast.ImportFrom):
                base = here.split(".")[: len(here.split(".")) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else []))
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            graph[name] |= {t for t in targets if t in modules and t != name}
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


def test_the_checker_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle():
    graph = import_graph()
    assert cycles(graph) == []
    assert "mbwpipe._version" in graph["mbwpipe.formats.params"]  # the graph sees relative imports


_HEAVY = ("numpy", "numba", "scipy", "pandas", "mcap", "rerun", "pydantic", "rich", "matplotlib", "threadpoolctl")


def _loaded_after(code: str) -> set[str]:
    """The heavy top-level packages a fresh interpreter has loaded after running ``code``."""
    import subprocess
    import sys

    probe = f"{code}\nimport sys\nprint('\\nloaded:', *sorted({{m.split('.')[0] for m in sys.modules}}))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    return set(out.rpartition("\nloaded:")[2].split()) & set(_HEAVY)


def test_help_loads_no_numerics():
    # issue 14: `mbwpipe --help` and `mbwpipe COMMAND --help` under 0.3 s; numba alone costs 136 ms, typer's
    # pydantic validators and rich's help formatter 0.3-0.6 s: none of them is needed to print the help
    assert _loaded_after("import mbwpipe") == set()
    run = ("import sys\nfrom mbwpipe.cli import app\nsys.argv = ['mbwpipe'{}]\n"
           "try:\n    app()\nexcept SystemExit as e:\n    assert e.code == 0, e.code")
    assert _loaded_after(run.format(", '--help'")) == set()
    import typer

    from mbwpipe.cli import app

    commands = sorted(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert {"characterize", "identify", "compensate", "evaluate", "diagnose", "blind", "sweep", "view"} <= set(commands)
    for command in commands:
        assert _loaded_after(run.format(f", '{command}', '--help'")) == set(), command


def test_the_lazy_package_still_gives_its_names():
    import mbwpipe

    for name in mbwpipe.__all__:
        assert getattr(mbwpipe, name) is not None
    assert set(mbwpipe.__all__) <= set(dir(mbwpipe))
    import pytest

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mbwpipe.nope  # noqa: B018
