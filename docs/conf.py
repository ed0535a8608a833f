"""Sphinx configuration of lfexplorer's documentation.

Build it (warnings are errors, nothing is fetched from the network) with::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

Two things are generated here, each time the build starts, into ``docs/_generated/``
(git-ignored, rewritten only where their text changed):

* the API pages, one per package, from the names its ``__init__`` exports (``__all__``), so
  a name added to or removed from a package's namespace shows up without editing the docs;
* copies of ``notebooks/*.ipynb``, which myst-nb renders as they are stored (never executed).
"""

from __future__ import annotations

import enum
import importlib
import inspect
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
GENERATED = DOCS / "_generated"

sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(ROOT))

import lfexplorer  # noqa: E402 (after the path is set)

project = "lfexplorer"
author = "the lfexplorer developers"
copyright = "the lfexplorer developers"
release = lfexplorer.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "myst_nb",
    "mathml",
]

exclude_patterns = ["_build", "**.ipynb_checkpoints"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"

# Math becomes MathML at build time (docs/_ext/mathml.py): no MathJax from a CDN.
html_math_renderer = "mathml"

# Notebooks are shown as they are committed (without outputs): executing them takes minutes.
nb_execution_mode = "off"
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"
autosummary_generate = False
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

html_theme = "furo"
html_title = f"lfexplorer {release}"
html_static_path = ["_static"]
html_css_files = ["lfexplorer.css"]
html_theme_options = {"navigation_with_keys": True}
html_last_updated_fmt = None
html_copy_source = False
pygments_style = "sphinx"
# Literal blocks in docstrings are mostly formulas and shapes, not code: no Python colouring.
highlight_language = "text"

# The layers whose public names the API reference lists, in the order of the layers.
API_PACKAGES = {
    "lfexplorer": "The package namespace",
    "lfexplorer.engine": "The analysis engine",
    "lfexplorer.formation": "The formation layer",
    "lfexplorer.montecarlo": "The Monte-Carlo layer",
}

# Sections of the namespace page, by the module an object is defined in.
NAMESPACE_SECTIONS = (
    ("lfexplorer.engine", "Uncertain systems, IQCs and worst-case gains"),
    ("lfexplorer.formation", "The formation, its analysis and its rotor limits"),
    ("lfexplorer.bounds", "The formation, its analysis and its rotor limits"),
    ("lfexplorer.montecarlo", "The Monte-Carlo lower bound and the worst case"),
    ("lfexplorer", "Services: cache, sweeps, sensitivities, design, string stability"),
)


def _write_if_changed(path: Path, text: str | bytes) -> None:
    data = text.encode() if isinstance(text, str) else text
    if path.exists() and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def _directive(full_name: str, obj: object) -> str:
    if inspect.isclass(obj) and issubclass(obj, enum.Enum):  # list its values too
        return f".. autoclass:: {full_name}\n   :show-inheritance:\n   :undoc-members:\n"
    if inspect.isclass(obj):
        return f".. autoclass:: {full_name}\n   :show-inheritance:\n"
    if callable(obj):
        return f".. autofunction:: {full_name}\n"
    return f".. autodata:: {full_name}\n   :no-value:\n"


def _comment_of(package: str, name: str) -> str:
    """The ``#:`` comment above ``name``'s assignment in one of ``package``'s modules ("" if
    none): a constant's documentation (an int or a dict has no docstring of its own)."""
    folder = Path(importlib.import_module(package).__file__).parent
    pattern = re.compile(rf"((?:^#:.*\n)+){re.escape(name)}\s*[:=]", re.M)
    for path in sorted(folder.rglob("*.py")):
        found = pattern.search(path.read_text())
        if found:
            return " ".join(line[2:].strip() for line in found.group(1).splitlines())
    return ""


def _constant(full_name: str, obj: object, package: str) -> list[str]:
    """A constant as a plain ``py:data`` entry: its value and its ``#:`` comment."""
    value = repr(obj)
    lines = [f".. py:data:: {full_name}"]
    if len(value) <= 80 and "\n" not in value:
        lines.append(f"   :value: {value}")
    lines.append("")
    comment = _comment_of(package, full_name.rsplit(".", 1)[1])
    if comment:
        lines += [f"   {comment}", ""]
    return lines


def _section(title: str, entries: list[tuple[str, object]], package: str) -> list[str]:
    documented = [(n, o) for n, o in entries if inspect.isclass(o) or callable(o)]
    constants = [(n, o) for n, o in entries if not (inspect.isclass(o) or callable(o))]
    lines = [title, "-" * len(title), ""]
    if documented:
        lines += [".. autosummary::", "", *(f"   {name}" for name, _ in documented), ""]
    for name, obj in documented:
        lines += [_directive(f"{package}.{name}", obj), ""]
    for name, obj in constants:
        lines += _constant(f"{package}.{name}", obj, package)
    return lines


def _public(package: str) -> list[tuple[str, object]]:
    module = importlib.import_module(package)
    names = sorted((n for n in module.__all__ if not n.startswith("_")), key=str.lower)
    return [(name, getattr(module, name)) for name in names]


def _namespace_page() -> str:
    title = API_PACKAGES["lfexplorer"] + ": ``import lfexplorer as lf``"
    lines = [title, "=" * len(title), "", ".. module:: lfexplorer", ""]
    lines += [
        "Every name below is exported by ``lfexplorer/__init__.py`` (its ``__all__``); "
        f"this is version ``{lfexplorer.__version__}`` (``lf.__version__``).",
        "",
    ]
    grouped: dict[str, list[tuple[str, object]]] = {}
    for name, obj in _public("lfexplorer"):
        origin = getattr(obj, "__module__", "lfexplorer") or "lfexplorer"
        sections = (title for prefix, title in NAMESPACE_SECTIONS if origin.startswith(prefix))
        # the last section (services) takes whatever no other one claims
        grouped.setdefault(next(sections, NAMESPACE_SECTIONS[-1][1]), []).append((name, obj))
    for section in dict.fromkeys(title for _, title in NAMESPACE_SECTIONS):
        if section in grouped:
            lines += _section(section, grouped[section], "lfexplorer")
    return "\n".join(lines)


def _layer_page(package: str) -> str:
    title = f"{API_PACKAGES[package]}: ``{package}``"
    lines = [title, "=" * len(title), "", f".. automodule:: {package}", "   :no-members:", ""]
    own, shared = [], []
    for name, obj in _public(package):
        (shared if getattr(lfexplorer, name, None) is obj else own).append((name, obj))
    if shared:
        lines += [
            "Also exported here, and documented with the package namespace:",
            "",
            *(f"* :py:obj:`{package}.{name} <lfexplorer.{name}>`" for name, _ in shared),
            "",
        ]
    if own:
        lines += _section("Names of this layer", own, package)
    return "\n".join(lines)


def _generate_api() -> None:
    pages = {"lfexplorer": _namespace_page()}
    pages |= {package: _layer_page(package) for package in list(API_PACKAGES)[1:]}
    for package, text in pages.items():
        _write_if_changed(GENERATED / "api" / f"{package}.rst", text + "\n")
    stale = {p for p in (GENERATED / "api").glob("*.rst") if p.stem not in pages}
    for path in stale:
        path.unlink()


def _copy_notebooks() -> None:
    target = GENERATED / "notebooks"
    sources = sorted((ROOT / "notebooks").glob("*.ipynb"))
    for source in sources:
        _write_if_changed(target / source.name, source.read_bytes())
    for path in target.glob("*.ipynb"):
        if path.name not in {s.name for s in sources}:
            path.unlink()


_generate_api()
_copy_notebooks()
