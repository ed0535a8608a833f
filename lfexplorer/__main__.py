"""Command line: ``lfexplorer example`` analyses the built-in robust-control loop."""

from __future__ import annotations

import argparse
import json
import sys
import time

from . import __version__
from .analysis import Status, worst_case_gain
from .examples import actuator_delay_loop

EXIT_OK, EXIT_BAD_INPUT, EXIT_UNBOUNDED = 0, 2, 3


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lfexplorer",
        description="Guaranteed finite-horizon worst-case gains of uncertain systems "
        "(IQC + Riccati differential equations).",
    )
    parser.add_argument("--version", action="version", version=f"lfexplorer {__version__}")
    commands = parser.add_subparsers(dest="command")
    example = commands.add_parser(
        "example",
        help="analyse the built-in loop: mass-spring plant, PD control, uncertain actuator, "
        "delayed position measurement, force disturbance",
        description="Bound ||p(T)|| [m] of the built-in loop for every force disturbance with "
        "||d||_2 <= 1 N s^0.5, every actuator uncertainty ||Delta||_inf <= BOUND and every "
        "measurement delay in [0, MAX_DELAY] s.",
    )
    example.add_argument(
        "--bound",
        type=float,
        default=0.2,
        help="relative actuator uncertainty ||Delta||_inf, >= 0 (default 0.2)",
    )
    example.add_argument(
        "--max-delay",
        type=float,
        default=0.3,
        help="largest measurement delay [s], >= 0 (default 0.3)",
    )
    example.add_argument(
        "--horizon", type=float, default=10.0, help="horizon T [s], > 0 (default 10)"
    )
    example.add_argument(
        "--measure",
        choices=("terminal", "energy"),
        default="terminal",
        help="terminal: ||e(T)||; energy: ||e||_2 on [0, T] (default terminal)",
    )
    example.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["example", *(argv or [])])
    start = time.perf_counter()
    try:
        system = actuator_delay_loop(bound=args.bound, max_delay=args.max_delay)
        result = worst_case_gain(system, args.horizon, measure=args.measure)
    except (ValueError, TypeError) as error:
        print(f"lfexplorer: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    elapsed = time.perf_counter() - start
    if args.json:
        print(
            json.dumps(
                {
                    "bound": result.gamma if result.bounded else None,
                    "nominal_gain": result.nominal_gamma,
                    "status": result.status.value,
                    "message": result.message,
                    "elapsed_s": elapsed,
                    "riccati_solves": result.riccati_solves,
                    "horizon_s": result.horizon,
                    "measure": result.measure,
                }
            )
        )
    else:
        print(f"system        {system.describe()}")
        print(f"horizon       T = {result.horizon:g} s, measure = {result.measure}")
        print(f"nominal gain  {result.nominal_gamma:.6g} m per unit ||d||_2 (no uncertainty)")
        if result.bounded:
            print(f"upper bound   {result.gamma:.6g} m per unit ||d||_2 (guaranteed)")
        print(f"status        {result.status.value}: {result.message}")
        print(
            f"runtime       {elapsed:.3f} s ({result.riccati_solves} Riccati solves, "
            f"{result.states} states in the extended system)"
        )
    if result.status in (Status.BOUNDED, Status.STOPPED_EARLY):
        return EXIT_OK
    return EXIT_UNBOUNDED


if __name__ == "__main__":
    sys.exit(main())
