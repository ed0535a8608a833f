"""The dashboard's background work between requests: the neighbours of the slider positions
analysed into the cache, the trend of the bound along the last moved slider, every follower's
bound; a mixin of :class:`~lfexplorer.dashboard.scheduler.Scheduler`.
"""

from __future__ import annotations

import dataclasses
import math

from ..background import JobCancelled, JobFailed
from ..cache import canonical
from ..formation import ALL_FIELDS, FIELDS, Scenario, field_value, replace_fields

#: Steps either side of the current value drawn in the bound-vs-parameter plot.
TREND_STEPS = 10


class Prefetch:
    """Analyses of nearby values into the shared cache while the dashboard is idle."""

    def neighbours(self) -> list[Scenario]:
        """The scenarios one slider step from the current values, nested fields first."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError):
            return []
        found = []
        for name, field in FIELDS.items():
            value = getattr(scenario, name)
            for sign in (1, -1):
                moved = round(value + sign * field.step, 9)
                if field.allows(moved):
                    try:
                        found.append(canonical(dataclasses.replace(scenario, **{name: moved})))
                    except ValueError:
                        continue
        return found

    def followers(self) -> list[Scenario]:
        """The current values observed at each follower 1 .. N-1 ([] for a pair; the last
        follower as ``observed=None``, the scenario the dashboard's 0 means)."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError):
            return []
        last = scenario.vehicles - 1
        if last <= 1:
            return []
        return [
            canonical(dataclasses.replace(scenario, observed=None if k == last else k))
            for k in range(1, last + 1)
        ]

    def _refresh_followers(self):
        """Every follower's stored bound (the current analysis for the observed one).

        One refresh at a time, each reading the values and the analysis when it starts: the
        last one to start is the last to publish."""
        with self._followers_lock:
            bounds = []
            current = self.analysis
            for scenario in self.followers():
                if current is not None and canonical(current.scenario) == scenario:
                    bounds.append(current.gamma)
                    continue
                stored = self.cache.cached_analysis(scenario)
                bounds.append(math.nan if stored is None else stored.gamma)
            self.follower_bounds = tuple(bounds)

    def _prefetch(self, generation: int):
        # The other followers first (the followers table), then the neighbours (the sliders).
        followers = self.followers()
        for scenario in followers + self.neighbours():
            if not self._current(generation):
                return
            if self.design_state == "running":  # the design has the cores; it moves on after
                self.prefetching = ""
                return
            if self.cache.has_analysis(scenario):
                continue
            if scenario in followers:
                changed = f"follower {scenario.observed_follower}"
            else:
                changed = next(
                    f"{name} = {getattr(scenario, name):g}"
                    for name in FIELDS
                    if getattr(scenario, name) != getattr(self.scenario(), name)
                )
            job = self._board.acquire(scenario)
            with self._lock:
                if not self._current(generation):
                    self._board.release(scenario, job)
                    return
                self._held.append((scenario, job))
            self.prefetching = f"analysing the neighbour {changed} in the background"
            try:
                job.result()
            except (JobCancelled, JobFailed):
                pass
            with self._lock:
                if (scenario, job) in self._held:
                    self._held.remove((scenario, job))
            self._board.release(scenario, job)
            if self._current(generation):
                self._refresh_trend()
                self._refresh_followers()
        if self._current(generation):
            self.prefetching = ""

    def _refresh_trend(self):
        """Stored bounds along the field moved last, around the current value."""
        try:
            scenario = self.scenario()
        except (TypeError, ValueError):
            return
        name = self.moved
        field = ALL_FIELDS[name]
        value = field_value(scenario, name)
        values, bounds = [], []
        for k in range(-TREND_STEPS, TREND_STEPS + 1):
            candidate = round(value + k * field.step, 9)
            if not field.allows(candidate):
                continue
            try:
                stored = self.cache.cached_analysis(replace_fields(scenario, {name: candidate}))
            except ValueError:
                continue
            if stored is not None:
                values.append(candidate)
                bounds.append(stored.gamma)
        self.trend = (name, tuple(values), tuple(bounds), value)
