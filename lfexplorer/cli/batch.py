"""The commands that analyse many scenarios through the shared cache: ``sweep``,
``sensitivity`` and ``design``. Each takes the parsed arguments and returns the exit code.
"""

from __future__ import annotations

import math
import sys

from .._records import (
    monte_carlo_record,
)
from .._validation import worker_count
from ..formation import field_value, out_of_range
from .options import EXIT_FAILED, EXIT_OK, EXIT_UNBOUNDED, BadInput, batch_inputs, checked_scenario
from .output import cli_message, emit, finite_or_none, metres_text
from .parser import SWEEP_ALIASES
from .progress import progress_bar


def run_sweep(args) -> int:
    from ..cache import ResultCache  # noqa: PLC0415
    from ..sweep import parse_range, scenarios_along, sweep  # noqa: PLC0415

    base = checked_scenario(args)
    name = SWEEP_ALIASES.get(args.param[0], args.param[0])
    try:
        values = parse_range(args.param[1])
        scenarios = scenarios_along(base, name, values)
    except (TypeError, ValueError) as error:
        raise BadInput(f"argument --param: {error}") from error
    for value in values:
        for message in out_of_range({name: value}):
            if args.strict:
                raise BadInput(f"argument --param: {message} (--strict)")
            print(f"lfexplorer sweep: warning: argument --param: {message}", file=sys.stderr)
    try:
        worker_count(args.n_jobs, name="--n-jobs")
    except ValueError as error:
        raise BadInput(f"argument {error}") from error
    cache = ResultCache(args.cache) if args.cache is not None else None

    def progress(done, total):
        if not args.json and sys.stderr.isatty():
            print(f"\r{done} of {total} scenarios", end="", file=sys.stderr, flush=True)

    result = sweep(
        scenarios,
        n_jobs=args.n_jobs,
        backend=args.backend,
        scheduler=args.scheduler,
        cache=cache,
        progress=progress,
    )
    if args.json:
        emit(
            {
                "command": "sweep",
                "parameter": name,
                "status": result.status,
                "message": result.message,
                "elapsed_s": result.elapsed,
                "rows": [
                    {**row, "message": row["message"] if a is None else cli_message(a)}
                    for row, a in zip(result.rows(), result.analyses, strict=True)
                ],
            }
        )
    else:
        print(f"sweep of {name}: {result.message}")
        width = max(12, len(name))
        print(f"{name:>{width}}  {'bound [m]':>10}  {'status':<24}  cached")
        for row in result.rows():
            bound = "none" if row["bound_m"] is None else f"{row['bound_m']:.4f}"
            print(f"{row[name]:>{width}g}  {bound:>10}  {row['status']:<24}  {row['cached']}")
    if result.status == "failed":
        return EXIT_FAILED
    return EXIT_OK if all(math.isfinite(g) for g in result.gammas) else EXIT_UNBOUNDED


def run_sensitivity(args) -> int:
    from ..sensitivities import sensitivity  # noqa: PLC0415

    scenario, cache = batch_inputs(args)
    try:
        with progress_bar("sensitivity", shown=not args.json) as bar:
            result = sensitivity(
                scenario,
                fields=args.fields,
                step=args.step,
                n_jobs=args.n_jobs,
                backend=args.backend,
                scheduler=args.scheduler,
                cache=cache,
                progress=bar,
            )
    except (TypeError, ValueError) as error:
        name = getattr(error, "argument", None)
        option = f"--{name}" if name in ("fields", "step") else "input"
        raise BadInput(f"argument {option}: {error}") from error
    if args.json:
        emit(
            {
                "command": "sensitivity",
                "status": result.status,
                "message": result.message,
                "elapsed_s": result.elapsed,
                "step": result.step,
                "bound_m": finite_or_none(result.base.gamma),
                "base_status": result.base.status.value,
                "fields": result.rows(),
            }
        )
    else:
        print(f"bound {result.base.gamma:.4f} m ({result.base.status.value}); {result.message}")
        width = max([len(f.name) for f in result.fields] + [5])
        print(
            f"{'field':<{width}}  {'value':>9}  {'below [m]':>9}  {'above [m]':>9}  "
            f"{'elasticity':>10}  status"
        )
        for entry in result.ranked():
            elasticity = (
                f"{round(entry.elasticity, 3) + 0.0:+.3f}"
                if math.isfinite(entry.elasticity)
                else "-"
            )
            print(
                f"{entry.name:<{width}}  {entry.value:>9.4g}  {metres_text(entry.bound_below)}"
                f"  {metres_text(entry.bound_above)}  {elasticity:>10}  {entry.status}"
            )
    if result.status == "failed":
        return EXIT_FAILED
    return EXIT_OK if result.status == "complete" else EXIT_UNBOUNDED


def run_design(args) -> int:
    from ..design import DEFAULT_OVER, design  # noqa: PLC0415

    scenario, cache = batch_inputs(args)

    def progress(iteration, drift, message):
        if not args.json:
            print(f"  {message} (certified drift {drift:.4f} m)", file=sys.stderr, flush=True)

    try:
        result = design(
            scenario,
            over=DEFAULT_OVER if args.over is None else tuple(args.over),
            margin_share=args.margin_share,
            robustness=args.robustness,
            time_budget=args.time_budget,
            runs=args.runs,
            n_jobs=args.n_jobs,
            backend=args.backend,
            scheduler=args.scheduler,
            cache=cache,
            progress=progress,
            polish=args.polish,
        )
    except (TypeError, ValueError) as error:
        name = getattr(error, "argument", None)
        options = ("over", "margin_share", "robustness", "time_budget", "runs")
        option = f"--{name.replace('_', '-')}" if name in options else "input"
        raise BadInput(f"argument {option}: {error}") from error
    peak = result.peak
    if args.json:
        emit(
            {
                "command": "design",
                "status": result.status,
                "message": result.message,
                "elapsed_s": result.elapsed,
                "start_drift_m": finite_or_none(result.start_drift),
                "drift_m": finite_or_none(result.drift),
                "improvement": None if math.isnan(result.improvement) else result.improvement,
                "feasible": result.feasible,
                "values": result.values,
                "actuators": None if peak is None else peak.rows()[0],
                "robust_drift_m": None
                if result.robust is None
                else finite_or_none(result.robust.gamma),
                "monte_carlo": None
                if result.monte_carlo is None
                else monte_carlo_record(result.monte_carlo),
                "iterates": result.rows(),
            }
        )
    else:
        print(result.message)
        width = max(len(name) for name in result.over)
        for name in result.over:
            before, after = float(field_value(scenario, name)), result.values[name]
            print(f"  {name:<{width}}  {before:>8.4g} -> {after:<8.4g}")
        if peak is not None:
            print(f"actuators     {peak.message}")
    if result.status in ("no bound", "infeasible start"):
        return EXIT_UNBOUNDED
    return EXIT_OK
