"""Module and function sizes: one job per module, functions a reader can hold in mind.

A module has at most :data:`MAX_MODULE_LINES` lines and a function at most
:data:`MAX_FUNCTION_LINES` lines of code (its docstring left out). What is still over is listed
below, to be split next: the test fails when anything else grows over a limit, and when a
listed one has come under it (strike it from the list then), so the lists only shrink.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lfexplorer"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80

#: Modules still over the limit (path below lfexplorer/).
LONG_MODULES: set[str] = set()
#: Functions still over the limit (path below lfexplorer/, qualified name).
LONG_FUNCTIONS = {
    ("animation.py", "replay_figure"),
    ("dashboard/scheduler.py", "Scheduler._run_study"),
    ("design/search.py", "design"),
    ("engine/piecewise_gain.py", "piecewise_worst_case_gain"),
    ("formation/cells.py", "cover_delays"),
    ("formation/certificate.py", "_delay_cells"),
    ("formation/shift.py", "shift_preconditions"),
    ("formation/shifted_bound.py", "shifted_bound"),
}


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


def test_no_new_module_or_function_over_the_limits():
    modules, functions = _sizes()
    long_modules = {name for name, lines in modules.items() if lines > MAX_MODULE_LINES}
    long_functions = {key for key, lines in functions.items() if lines > MAX_FUNCTION_LINES}
    assert long_modules <= LONG_MODULES, sorted(long_modules - LONG_MODULES)
    assert long_functions <= LONG_FUNCTIONS, sorted(long_functions - LONG_FUNCTIONS)


def test_the_lists_of_what_is_still_long_are_up_to_date():
    modules, functions = _sizes()
    shrunk = sorted(name for name in LONG_MODULES if modules.get(name, 0) <= MAX_MODULE_LINES)
    assert not shrunk, f"now within {MAX_MODULE_LINES} lines: strike {shrunk} from LONG_MODULES"
    done = sorted(key for key in LONG_FUNCTIONS if functions.get(key, 0) <= MAX_FUNCTION_LINES)
    assert not done, f"now within {MAX_FUNCTION_LINES} lines: strike {done} from LONG_FUNCTIONS"
