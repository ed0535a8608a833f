"""Benchmark: the dashboard's Monte-Carlo study on the paper scenario.

Run: ``python benchmarks/bench_monte_carlo.py [--runs 1000] [--before COMMIT]``.

The dashboard's targets, on this 2-core machine with an IQC analysis running at the same time:
``lf.monte_carlo(lf.paper_scenario(), runs=1000, seed=0, n_jobs=2)`` (worst-case
disturbance, the analysis given) shows its first 200 runs within 2 s and all 1000 within 8 s.
Prints, for the working tree and (``--before``) for an earlier commit measured the same way
in the same run: the first study of a fresh process (worker start-up included), then with the
workers up the time to the first 200 runs, to all runs, runs/s and the lower bound, alone and
with ``lf.analyze(lf.paper_scenario())`` computed over and over in another process meanwhile.
``--throughput`` adds the throughput figures (8000 random runs, speed-up from 1 to 2 jobs, the
gap to the upper bound). The machine may be shared: compare numbers of one run only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time

PAPER_SECONDS, PAPER_RUNS = 5053.0, 8000
FIRST, TOTAL_TARGET, FIRST_TARGET = 200, 8.0, 2.0


#: An IQC analysis of the paper scenario over and over (with its own worker processes).
BUSY = "import lfexplorer as lf\nscenario = lf.paper_scenario()\nwhile True: lf.analyze(scenario)"


def _start(command, **options) -> subprocess.Popen:
    """A process in a session of its own (:func:`_stop` ends it and all it started)."""
    return subprocess.Popen(command, start_new_session=True, **options)


def _stop(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


def _study(lf, scenario, analysis, runs, n_jobs):
    """``(seconds to the first FIRST runs, seconds to all, result)``."""
    began = time.perf_counter()
    first = []

    def on_partial(result):
        if not first and result.runs >= FIRST:
            first.append(time.perf_counter() - began)

    result = lf.monte_carlo(
        scenario,
        runs=runs,
        seed=0,
        n_jobs=n_jobs,
        disturbance="worst-case",
        analysis=analysis,
        on_partial=on_partial,
    )
    total = time.perf_counter() - began
    return (first[0] if first else total), total, result


def child(runs: int) -> dict:
    """The measurements of the lfexplorer on sys.path (printed as JSON by ``--child``)."""
    import lfexplorer as lf  # noqa: PLC0415

    scenario = lf.paper_scenario()
    began = time.perf_counter()
    analysis = lf.analyze(scenario)
    out = {"analysis_seconds": time.perf_counter() - began, "gamma": analysis.gamma}
    first, total, _ = _study(lf, scenario, analysis, FIRST, 2)  # starts the workers
    out["cold"] = {"first": first, "total": total}
    for name in ("alone", "with IQC analysis"):
        busy = None
        if name != "alone":
            busy = _start([sys.executable, "-c", BUSY])
            time.sleep(3.0)  # let it get going
        try:
            first, total, result = _study(lf, scenario, analysis, runs, 2)
        finally:
            if busy is not None:
                _stop(busy)
        out[name] = {
            "first": first,
            "total": total,
            "runs_per_second": result.runs / total,
            "lower_bound": result.lower_bound,
            "worst_run": result.worst_run,
            "chunks": len(result.chunk_elapsed),
        }
    return out


def _measure(path: str | None, runs: int) -> dict:
    """Run :func:`child` in a fresh process, with ``path`` (a source tree) first on sys.path."""
    env = dict(os.environ)
    if path is not None:
        env["PYTHONPATH"] = path + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "numbers.json")
        command = [sys.executable, __file__, "--child", "--runs", str(runs), "--out", out]
        process = _start(command, env=env, stdout=subprocess.DEVNULL)
        code = process.wait()
        _stop(process)  # and what it left running (resource trackers, idle workers)
        if code:
            raise RuntimeError(f"the measurement failed (exit code {code})")
        with open(out) as numbers:
            return json.load(numbers)


def _print(label: str, numbers: dict, runs: int) -> None:
    cold = numbers["cold"]
    print(
        f"{label}: IQC analysis {numbers['analysis_seconds']:.1f} s (gamma "
        f"{numbers['gamma']:.5f} m); first study of the process (worker start-up included): "
        f"{FIRST} runs in {cold['total']:.1f} s"
    )
    for name in ("alone", "with IQC analysis"):
        m = numbers[name]
        ok_first = "ok" if m["first"] <= FIRST_TARGET else "MISSED"
        ok_total = "ok" if m["total"] <= TOTAL_TARGET else "MISSED"
        print(
            f"  {name:>17}: first {FIRST} runs {m['first']:5.2f} s ({ok_first}, target "
            f"{FIRST_TARGET:g} s), all {runs} {m['total']:5.2f} s ({ok_total}, target "
            f"{TOTAL_TARGET:g} s), {m['runs_per_second']:4.0f} runs/s, {m['chunks']} chunks; "
            f"lower bound {m['lower_bound']:.6f} m (run {m['worst_run']})"
        )


def throughput(runs: int, single_runs: int) -> None:
    """Throughput: random gusts, 1 and 2 jobs, the gap to the upper bound."""
    import lfexplorer as lf  # noqa: PLC0415

    scenario = lf.paper_scenario()
    # Start the worker processes.
    lf.monte_carlo(scenario, runs=50, n_jobs=2, chunk_size=25, disturbance="random")
    two = lf.monte_carlo(scenario, runs=runs, seed=0, n_jobs=2, disturbance="random")
    paper_rate = PAPER_RUNS / PAPER_SECONDS
    print(
        f"random gusts, n_jobs=2: {two.runs} runs in {two.elapsed:.1f} s, "
        f"{two.runs_per_second:.0f} runs/s; target 30 s for 8000: "
        f"{'ok' if two.elapsed * 8000 / two.runs <= 30 else 'MISSED'}; "
        f"paper {paper_rate:.2f} runs/s, ratio {two.runs_per_second / paper_rate:.0f}x"
    )
    one = lf.monte_carlo(scenario, runs=single_runs, seed=0, n_jobs=1, disturbance="random")
    print(
        f"random gusts, n_jobs=1: {one.runs} runs in {one.elapsed:.1f} s, "
        f"{one.runs_per_second:.0f} runs/s; speed-up 1 -> 2 jobs: "
        f"{two.runs_per_second / one.runs_per_second:.2f}x"
    )
    analysis = lf.analyze(scenario)
    worst = lf.monte_carlo(
        scenario, runs=runs, seed=0, n_jobs=2, disturbance="worst-case", analysis=analysis
    )
    for name, result in (("random", two), ("worst-case", worst)):
        gap = (analysis.gamma - result.lower_bound) / analysis.gamma
        # The bound covers the linearized loop: a nonlinear run above it is a limit of the
        # linearization (said as such); the linearized loop above it would be a bug.
        check = result.against(analysis.gamma)
        verdict = "BUG" if check.status == "contradiction" else check.status
        print(
            f"{name:>10} lower bound {result.lower_bound:.4f} m (run {result.worst_run}), "
            f"gap {100 * gap:.2f} % ({verdict}; paper 4.9 %, aim <= 2 % with worst-case)"
        )
        if check.status != "consistent":
            print(f"{'':>10} {check.message}")


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--before", help="an earlier commit to measure the same way")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument(
        "--throughput", action="store_true", help="also the throughput figures (8000 random runs)"
    )
    parser.add_argument("--throughput-runs", type=int, default=8000)
    args = parser.parse_args()
    if args.child:
        numbers = child(args.runs)
        with open(args.out, "w") as out:
            json.dump(numbers, out)
        return
    load = os.getloadavg()[0]
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, load average {load:.1f} at the start (shared machine: "
        "compare numbers of this run only)"
    )
    _print("working tree", _measure(None, args.runs), args.runs)
    if args.before:
        root = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True
        ).stdout.strip()
        with tempfile.TemporaryDirectory() as folder:
            archive = subprocess.run(
                ["git", "-C", root, "archive", args.before, "lfexplorer"],
                capture_output=True,
                check=True,
            ).stdout
            subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
            _print(f"commit {args.before}", _measure(folder, args.runs), args.runs)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    if args.throughput:
        throughput(args.throughput_runs, args.throughput_runs // 4)


if __name__ == "__main__":
    main()
