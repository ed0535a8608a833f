"""Module and function sizes: one job per module, functions a reader can hold in mind.

A module has at most :data:`MAX_MODULE_LINES` lines and a function at most
:data:`MAX_FUNCTION_LINES` lines of code (its docstring left out).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lfexplorer"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def _code_lines(function: ast.FunctionDef) -> int:
    body = function.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    return 0 if not body else body[-1].end_lineno - body[0].lineno + 1


def _functions(tree: ast.AST, prefix: str = ""):
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield f"{prefix}{node.name}", node
            yield from _functions(node, f"{prefix}{node.name}.")


def _sizes():
    modules, functions = {}, {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = path.relative_to(PACKAGE).as_posix()
        text = path.read_text()
        modules[name] = len(text.splitlines())
        for qualified, node in _functions(ast.parse(text)):
            functions[(name, qualified)] = _code_lines(node)
    return modules, functions


def test_no_module_or_function_over_the_limits():
    modules, functions = _sizes()
    long_modules = {name: lines for name, lines in modules.items() if lines > MAX_MODULE_LINES}
    long_functions = {
        f"{path}: {name}": lines
        for (path, name), lines in functions.items()
        if lines > MAX_FUNCTION_LINES
    }
    assert not long_modules, f"over {MAX_MODULE_LINES} lines: {long_modules}"
    assert not long_functions, f"over {MAX_FUNCTION_LINES} lines of code: {long_functions}"


def test_the_size_check_counts_code_lines_without_the_docstring():
    tree = ast.parse(
        'def f():\n    """Doc\n    string."""\n    a = 1\n\n    return a\n'
        "class C:\n    def m(self):\n        pass\n"
    )
    sizes = {name: _code_lines(node) for name, node in _functions(tree)}
    assert sizes == {"f": 3, "C.m": 1}
