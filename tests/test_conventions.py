"""One convention for every public callable of the package and its layers, as python-control's
``kwargs_test`` keeps one for its functions: what has a default is an option, and options are
keyword-only; ``n_jobs`` defaults to None everywhere (joblib's meaning: one job unless a
joblib backend context says otherwise); result statuses are enums."""

from __future__ import annotations

import dataclasses
import enum
import importlib
import inspect
import typing

import pytest

#: The packages whose ``__all__`` is the public interface.
PUBLIC_PACKAGES = (
    "lfexplorer",
    "lfexplorer.engine",
    "lfexplorer.formation",
    "lfexplorer.montecarlo",
)


def _public_objects():
    seen = {}
    for package in PUBLIC_PACKAGES:
        module = importlib.import_module(package)
        for name in module.__all__:
            obj = getattr(module, name)
            seen.setdefault(id(obj), (f"{package}.{name}", obj))
    return sorted(seen.values(), key=lambda item: item[0])


def _callables():
    for name, obj in _public_objects():
        if inspect.isfunction(obj):
            yield name, inspect.signature(obj)
        elif inspect.isclass(obj) and not dataclasses.is_dataclass(obj):
            for method_name, method in vars(obj).items():
                if inspect.isfunction(method) and not method_name.startswith("_"):
                    yield f"{name}.{method_name}", inspect.signature(method)


CALLABLES = dict(_callables())


def _positional_options(signature: inspect.Signature) -> list[str]:
    return [
        p.name
        for p in signature.parameters.values()
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is not p.empty
    ]


def test_there_are_public_callables_to_check():
    assert len(CALLABLES) > 30
    assert "lfexplorer.monte_carlo" in CALLABLES


@pytest.mark.parametrize("name", sorted(CALLABLES))
def test_options_are_keyword_only(name):
    """A parameter with a default can only be passed by name: ``f(subject, *, option=...)``."""
    assert not _positional_options(CALLABLES[name]), f"{name}: positional options"


@pytest.mark.parametrize(
    "name", sorted(n for n, s in CALLABLES.items() if "n_jobs" in s.parameters)
)
def test_n_jobs_defaults_to_none(name):
    assert CALLABLES[name].parameters["n_jobs"].default is None


def test_the_option_check_sees_a_positional_option():
    def f(scenario, fields=None, *, n_jobs=None): ...

    assert _positional_options(inspect.signature(f)) == ["fields"]


def test_result_statuses_are_enums():
    """Every public frozen result with a ``status`` field declares an enum for it."""
    statuses = {
        name: typing.get_type_hints(obj)["status"]
        for name, obj in _public_objects()
        if inspect.isclass(obj)
        and dataclasses.is_dataclass(obj)
        and "status" in {f.name for f in dataclasses.fields(obj)}
    }
    assert len(statuses) >= 5
    for name, annotation in statuses.items():
        is_enum = inspect.isclass(annotation) and issubclass(annotation, enum.Enum)
        assert is_enum, f"{name}.status is annotated {annotation!r}"
