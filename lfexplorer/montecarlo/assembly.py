"""A study's result from its chunks: every run's deviation, samples and gusts gathered in
run order, the status, the lower bound of each kind of gust and the summary message
(:func:`assembled`, used by :func:`lfexplorer.montecarlo.study.monte_carlo`)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..formation import saturated, saturation_margin
from .results import GUST_KINDS, MonteCarloResult, RunSamples, StudyStatus
from .sampling import DeltaSamples


def assembled(
    scenario,
    seed,
    runs,
    disturbance,
    parts,
    elapsed,
    chunk_size,
    n_jobs,
    backend,
    failure=None,
    rerun=0,
):
    """The :class:`MonteCarloResult` of the finished chunks ``parts`` (those of
    :func:`_simulated_part`, in any order) of a study of ``runs`` runs, ``elapsed`` [s] so far;
    ``failure`` why runs are missing (None: complete or cancelled), ``rerun`` how many chunks
    were run again."""
    parts = sorted(parts, key=lambda p: int(p["run_index"][0]))
    gathered = _gathered(parts, scenario.vehicles, scenario.observed_follower)
    index, samples, peaks = gathered.index, gathered.samples, gathered.peaks
    margin = saturation_margin(scenario)
    norms = np.linalg.norm(gathered.deviation, axis=1)
    diverged = int(np.count_nonzero(~np.isfinite(norms)))
    norms = np.where(np.isfinite(norms), norms, -np.inf)  # a diverged run bounds nothing
    if norms.size and diverged < norms.size:
        worst = int(np.argmax(norms))
        lower, worst_run = float(norms[worst]), int(index[worst])
    else:
        lower, worst_run = math.nan, -1
    by_kind = {
        GUST_KINDS[k]: float(norms[samples.gust_kind == k].max())
        for k in range(len(GUST_KINDS))
        if np.any(samples.gust_kind == k)
    }
    partial = index.size < runs
    status = (
        StudyStatus.COMPLETE
        if not partial
        else StudyStatus.INCOMPLETE
        if failure
        else StudyStatus.CANCELLED
    )
    message = _message(
        runs,
        index.size,
        lower,
        worst_run,
        elapsed,
        failure=failure,
        rerun=rerun,
        diverged=diverged,
        saturated_runs=int(saturated(peaks, margin).sum()),
        margin=margin,
    )
    return MonteCarloResult(
        scenario=scenario,
        seed=seed,
        requested_runs=runs,
        disturbance=disturbance,
        deviation=gathered.deviation,
        follower_deviation=gathered.followers,
        times=gathered.times,
        history=gathered.history,
        run_index=index,
        samples=samples,
        lower_bound=lower,
        worst_run=worst_run,
        lower_bound_by_kind=by_kind,
        linear_prediction=gathered.prediction,
        elapsed=elapsed,
        chunk_elapsed=tuple(float(p["elapsed"]) for p in parts),
        chunk_size=chunk_size,
        n_jobs=n_jobs,
        backend=backend,
        partial=partial,
        status=status,
        message=message,
        command_peaks=peaks,
        saturation_margin=margin,
    )


class _Gathered(NamedTuple):
    """The finished runs of a study's chunks, in run order (R runs, N vehicles, M times)."""

    index: np.ndarray  #: (R,) int, the runs' indices
    deviation: np.ndarray  #: (R, 2) ``delta_E(T)`` [m]
    followers: np.ndarray  #: (R, N - 1, 2) every follower's ``delta_k(T)`` [m]
    times: np.ndarray  #: (M,) the history's times [s]
    history: np.ndarray  #: (R, M) ``||delta_E(t)||`` [m]
    samples: RunSamples  #: what the runs drew
    prediction: np.ndarray  #: (R,) the linearized loop's figure [m] (nan where none)
    peaks: np.ndarray  #: (R, N) the demanded rotor command peaks [N]


def _gathered(parts, N: int, observed: int) -> _Gathered:
    """The runs of ``parts`` (sorted by their first run) joined (empty arrays without any)."""
    if not parts:
        empty = tuple(DeltaSamples.from_draws([]) for _ in range(N))
        nothing = np.zeros(0)
        samples = RunSamples(
            np.zeros((0, N - 1)), empty, nothing, nothing, nothing, nothing.astype(int), observed
        )
        return _Gathered(
            index=np.zeros(0, dtype=int),
            deviation=np.zeros((0, 2)),
            followers=np.zeros((0, N - 1, 2)),
            times=np.zeros(0),
            history=np.zeros((0, 0)),
            samples=samples,
            prediction=nothing,
            peaks=np.zeros((0, N)),
        )
    gusts = np.concatenate([p["gusts"] for p in parts])
    samples = RunSamples(
        np.concatenate([p["delays"] for p in parts]),
        tuple(DeltaSamples.stack([p["deltas"][i] for p in parts]) for i in range(N)),
        gusts[:, 0],
        gusts[:, 1],
        gusts[:, 2],
        np.concatenate([p["kind"] for p in parts]),
        observed,
    )
    return _Gathered(
        index=np.concatenate([p["run_index"] for p in parts]),
        deviation=np.concatenate([p["deviation"] for p in parts]),
        followers=np.concatenate([p["followers"] for p in parts]),
        times=parts[0]["times"],
        history=np.concatenate([p["history"] for p in parts]),
        samples=samples,
        prediction=np.concatenate([p["prediction"] for p in parts]),
        peaks=np.concatenate([p["peaks"] for p in parts]),
    )


def _message(
    runs, done, lower, worst_run, elapsed, *, failure, rerun, diverged, saturated_runs, margin
) -> str:
    """The study's summary: ``done`` of ``runs`` runs in ``elapsed`` [s] and the largest
    ``||delta_E(T)||`` ``lower`` [m] (run ``worst_run``); why it stopped early (``failure``, else
    cancelled); the ``rerun`` chunks run again, the ``diverged`` runs and the
    ``saturated_runs`` that drove a rotor command to its limit (``margin`` [N])."""
    partial = done < runs
    if done:
        message = (
            f"{done} of {runs} runs in {elapsed:.1f} s; largest ||delta_E(T)|| = "
            f"{lower:.4f} m (run {worst_run})"
        )
    else:
        message = f"none of the {runs} runs finished"
    if failure:
        message = f"incomplete: {failure}; {message}"
    elif partial and done:
        message = "cancelled: " + message
    elif partial:
        message = f"cancelled before any of the {runs} runs finished"
    if rerun:
        message += f"; {rerun} chunks run again after worker processes died"
    if diverged:
        message += (
            f"; {diverged} runs diverged in the simulator (not counted): a bug to report, or a "
            "member too fast for the step (max_step)"
        )
    if saturated_runs:
        message += (
            f"; {saturated_runs} runs drove a rotor command to its limit (margin {margin:.3g} N): "
            "there the nonlinear vehicle saturates and the linear guarantee does not describe it"
        )
    return message
