"""The layers: each imports only the layers before it, and the core no presentation library."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lfexplorer"
#: Module-name prefixes (below ``lfexplorer.``) of each layer, lowest first.
LAYERS = (
    ("utilities", ("_validation", "_version", "_files")),
    ("engine", ("engine",)),
    ("formation", ("formation",)),
    ("montecarlo", ("montecarlo",)),
    (
        "services",
        ("bounds", "cache", "sweep", "sensitivities", "design", "string_stability", "background"),
    ),
    (
        "interfaces",
        ("cli", "report", "standalone", "plots", "animation", "_records", "dashboard", "__main__"),
    ),
)


def _layer(module: str) -> int | None:
    """The layer of ``lfexplorer.<module>`` (None for the package itself, the facade)."""
    for rank, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return None


def _from_imports(path: Path, root: Path = PACKAGE):
    """``(node, base)`` of every ``from ... import`` of an lfexplorer module in the file (at
    the top or inside a function), ``base`` the imported-from module's name below
    ``lfexplorer`` as a list of parts (relative imports resolved; ``[]``: the package)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    package = parts[:-1]  # a package's __init__ lives in the package itself
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = package[: len(package) - node.level + 1]
            base += node.module.split(".") if node.module else []
        elif node.module == "lfexplorer" or (node.module or "").startswith("lfexplorer."):
            base = node.module.removeprefix("lfexplorer").removeprefix(".").split(".")
            base = [part for part in base if part]
        else:
            continue
        yield node, base


def _imports(path: Path, root: Path = PACKAGE):
    """``(line, module)`` of every lfexplorer module the file imports (below ``lfexplorer.``),
    relative imports resolved; ``from . import name`` counts as importing ``package.name`` if
    that is a module, else the package."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("lfexplorer."):
                    yield node.lineno, alias.name.removeprefix("lfexplorer.")
    for node, base in _from_imports(path, root):
        for alias in node.names:
            candidate = root.joinpath(*base, alias.name)
            is_module = candidate.with_suffix(".py").exists() or candidate.is_dir()
            yield node.lineno, ".".join([*base, alias.name] if is_module else base)


def _violations(root: Path = PACKAGE) -> list[str]:
    wrong = []
    for path in sorted(root.rglob("*.py")):
        module = ".".join(path.relative_to(root).with_suffix("").parts)
        rank = _layer(module)
        if rank is None:  # the package's namespace re-exports every layer
            continue
        for line, imported in _imports(path, root):
            target = _layer(imported)
            if target is None or target > rank:
                name = "the package namespace" if target is None else LAYERS[target][0]
                wrong.append(f"lfexplorer.{module}:{line} ({LAYERS[rank][0]}) imports {name}")
    return wrong


def _public_names(package: Path) -> set[str]:
    """The names a package's ``__init__`` lists in ``__all__``."""
    tree = ast.parse((package / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "__all__":
            return {element.value for element in node.value.elts}
    return set()


def _reaching_in(root: Path = PACKAGE) -> list[str]:
    """Imports from another layer that pass by its package: of a submodule of
    ``lfexplorer.<package>``, or of a name that package does not list in ``__all__``."""
    wrong = []
    for path in sorted(root.rglob("*.py")):
        module = ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        rank = _layer(module)
        if rank is None:
            continue
        for node, base in _from_imports(path, root):
            package = root / base[0] if base else root
            if not base or _layer(base[0]) in (None, rank) or not package.is_dir():
                continue
            where = f"lfexplorer.{module}:{node.lineno}"
            if len(base) > 1:
                wrong.append(f"{where} imports lfexplorer.{'.'.join(base)}, not its package")
                continue
            hidden = sorted(a.name for a in node.names if a.name not in _public_names(package))
            if hidden:
                wrong.append(f"{where} imports {hidden} that lfexplorer.{base[0]} does not export")
    return wrong


def test_other_layers_are_reached_through_their_packages():
    """What a layer takes from another one is exported by that layer's package (its
    ``__init__`` and ``__all__``): no module reaches into another layer's submodules."""
    assert not _reaching_in(), "\n".join(_reaching_in())


def test_the_reach_check_sees_an_import_past_the_package(tmp_path):
    root = tmp_path / "lfexplorer"
    (root / "engine").mkdir(parents=True)
    (root / "engine" / "__init__.py").write_text("from .analysis import gain\n__all__ = ['gain']\n")
    (root / "engine" / "analysis.py").write_text("def gain(): ...\ndef _inner(): ...\n")
    (root / "formation").mkdir()
    (root / "formation" / "__init__.py").write_text("")
    (root / "formation" / "good.py").write_text("from ..engine import gain\n")
    (root / "formation" / "bad.py").write_text(
        "def f():\n    from ..engine.analysis import gain\nfrom lfexplorer.engine import _inner\n"
    )
    assert _reaching_in(root) == [
        "lfexplorer.formation.bad:3 imports ['_inner'] that lfexplorer.engine does not export",
        "lfexplorer.formation.bad:2 imports lfexplorer.engine.analysis, not its package",
    ]


def test_every_module_has_a_layer():
    for path in PACKAGE.rglob("*.py"):
        module = ".".join(path.relative_to(PACKAGE).with_suffix("").parts)
        if module != "__init__":
            assert _layer(module) is not None, f"lfexplorer.{module} is in no layer of LAYERS"


def test_layers_import_only_the_layers_before_them():
    assert not _violations(), "\n".join(_violations())


def _module_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Each module (below ``lfexplorer.``) and the modules of its own layer it imports, at
    the top or inside a function; a package's ``__init__`` is named by the package."""
    graph = {}
    for path in sorted(root.rglob("*.py")):
        module = ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        rank = _layer(module)
        if rank is None:
            continue
        graph[module] = {
            imported
            for _, imported in _imports(path, root)
            if imported != module and _layer(imported) == rank
        }
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import cycles of ``graph`` (each once, from its smallest module), depth first."""
    found = set()
    for start in sorted(graph):
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for following in sorted(graph.get(node, ())):
                if following == start:
                    found.add(tuple(path))
                elif following not in path and following > start:
                    stack.append((following, [*path, following]))
    return [list(cycle) for cycle in sorted(found)]


def test_no_import_cycles_inside_a_layer():
    """Within each layer the modules import one another in one direction only: no cycle, not
    even through an import inside a function (the package ``__init__`` files that re-export
    their modules count as importing them)."""
    cycles = _cycles(_module_graph())
    assert not cycles, "\n".join(" -> ".join([*c, c[0]]) for c in cycles)


def test_the_cycle_check_sees_a_lazy_cycle(tmp_path):
    root = tmp_path / "lfexplorer"
    (root / "engine").mkdir(parents=True)
    (root / "engine" / "__init__.py").write_text("")
    (root / "engine" / "a.py").write_text("from .b import f\n")
    (root / "engine" / "b.py").write_text("def f():\n    from .a import g\n")
    assert _cycles(_module_graph(root)) == [["engine.a", "engine.b"]]


def test_the_layer_check_sees_wrong_imports(tmp_path):
    """The check is not vacuous: an engine module importing the formation (relatively, or the
    package's namespace by its name) is found; the formation importing the engine is not."""
    root = tmp_path / "lfexplorer"
    for folder in ("engine", "formation"):
        (root / folder).mkdir(parents=True)
        (root / folder / "__init__.py").write_text("")
    (root / "formation" / "scenario.py").write_text("from ..engine import analysis\n")
    (root / "engine" / "analysis.py").write_text("")
    (root / "engine" / "bad.py").write_text(
        "from ..formation import scenario\nfrom lfexplorer import Scenario\n"
    )
    assert _violations(root) == [
        "lfexplorer.engine.bad:1 (engine) imports formation",
        "lfexplorer.engine.bad:2 (engine) imports the package namespace",
    ]


def test_core_imports_no_panel_no_plotting_and_no_python_control():
    code = (
        "import sys, lfexplorer, lfexplorer.engine.analysis, lfexplorer.engine.examples\n"
        "names = ('panel', 'bokeh', 'holoviews', 'matplotlib', 'control')\n"
        "bad = [m for m in names if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    output = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert output == ""


def test_the_lp_solver_writes_nothing_on_the_c_stdout():
    """HiGHS prints a banner on file descriptor 1 unless told not to before it gets a model
    (``--json`` output would be corrupted); no file descriptor is redirected for it."""
    code = (
        "from lfexplorer.engine._cutting_plane import _IncrementalLP\n"
        "lp = _IncrementalLP(3)\n"
        "lp.highs.run()\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout == ""
