"""Fitting a subject's model to a recording: free parameters on unit ranges, a sensor offset and gain, a budget.

:class:`Problem` holds a recording (and its held-out part: a second recording, or the odd
ones of :data:`HOLDOUT_BLOCKS` interleaved blocks) and fits a set of mechanisms: events
and shape first (scans), then a bounded least-squares refinement from several starts within
a budget of simulations. :func:`calibrate` profiles out the sensor's offset and gain in
closed form. The result is a :class:`Model`.
"""

from __future__ import annotations

from dataclasses import dataclass

import itertools

import numpy as np
from scipy.optimize import least_squares

from kernel.validation import ParameterError

from .locate import noise_model
from .recording import Recording

HOLDOUT_BLOCKS = 8
NOMINAL_EVALUATIONS = 120  # simulations for the nominal refit
FAILED = 1e9  # residual value where the model refuses the parameters
EXPLORE_UNITS = (0.1, 0.3, 0.5, 0.7, 0.9)  # places in a new parameter's range tried before the fit
FINITE_STEP = 1e-2  # of a parameter's (log) range: a step that spans the roughness of event-driven costs
EVENT_SHARE = 0.7  # of a nominal refit's simulations spent on the events and shape (see Problem.fit)
RESTARTS = 4  # least-squares runs, each from the last one's best point
LATE_SHARE = 0.25  # of a fit's budget, spent again on the smooth parameters after a late scan moved the fit
# A late scan moves the fit only for this much evidence [nats] under the refit residual's AR(1) noise: as much as
# naming a mechanism takes (engine.EVIDENCE_NATS), so a grid point does not win on the noise alone
LATE_NATS = 12.0
JOINT_MAX = 2  # new parameters of one mechanism scanned jointly (EXPLORE_UNITS on each: 25 points for two)
DISTINCT_COST = 0.02  # costs closer than this (relative) are one basin: the mechanism does about nothing


@dataclass
class Model:
    """A fit of a set of mechanisms to a recording.

    Attributes
    ----------
    mechanisms : frozenset of str
    values : dict
        Fitted values of the free parameters (SI units as named).
    offset, gain : float
        The sensor's offset (unit of the recording) and gain [-], profiled out in closed form.
    prediction : numpy.ndarray
        The model on the recording, gain and offset included.
    rmse_fit, rmse_holdout : float
        RMSE on the fitted and on the held-out samples (unit of the recording).
    holdout_residual : numpy.ndarray
        The residual on the held-out samples.
    evaluations : int
        Simulations the fit used.
    """

    mechanisms: frozenset
    values: dict  # fitted values of the free parameters
    offset: float
    prediction: np.ndarray  # on the recording (gain and offset included)
    rmse_fit: float
    rmse_holdout: float
    holdout_residual: np.ndarray
    evaluations: int
    gain: float = 1.0




def free_parameters(subject, mechanisms):
    """The parameters a fit of ``mechanisms`` moves: the nominal ones, then each mechanism's.

    Parameters
    ----------
    subject : Subject
        Its ``free_nominal`` and ``free_mechanism`` declarations.
    mechanisms : iterable of str

    Returns
    -------
    list of Free
        One per name (a mechanism's declaration replaces a nominal one of the same name).
    """
    free = {item.name: item for item in subject.free_nominal}
    for name in sorted(mechanisms):
        for item in subject.free_mechanism.get(name, ()):
            free[item.name] = item
    return list(free.values())


VANISH_UNITS = 0.01  # the bottom 1 % of a vanishing parameter's range is 0: the term switched off


def to_unit(item, value):
    """The parameter's place in its range, 0 at the low end and 1 at the high end (log or linear)."""
    if getattr(item, "vanish", False) and value <= item.low:
        return 0.0
    if item.log:
        return (np.log(value) - np.log(item.low)) / (np.log(item.high) - np.log(item.low))
    return (value - item.low) / (item.high - item.low)


def from_unit(item, x):
    """A parameter's value at place ``x`` of its range (inverse of :func:`to_unit`).

    Parameters
    ----------
    item : Free
        The parameter: its range and whether it is log-scaled or may vanish.
    x : float
        The place in [0, 1]; at or below ``VANISH_UNITS`` a vanishing parameter is 0.

    Returns
    -------
    float
        The value in the parameter's own unit.
    """
    if getattr(item, "vanish", False) and x <= VANISH_UNITS:
        return 0.0
    if item.log:
        return float(np.exp(np.log(item.low) + x * (np.log(item.high) - np.log(item.low))))
    return float(item.low + x * (item.high - item.low))


def calibrate(measured, predicted, mask, gain_range=(1.0, 1.0)):
    """Sensor gain and offset [unit of the recording] that best map ``predicted`` onto ``measured``.

    Least squares over the samples of ``mask``, the gain clipped to ``gain_range`` (a
    gain fixed at 1 leaves the offset alone: the mean error).
    """
    y, x = measured[mask], predicted[mask]
    low, high = gain_range
    gain = 1.0
    if high > low:
        spread = x - x.mean()
        denominator = float(spread @ spread)
        gain = float(np.clip((spread @ (y - y.mean())) / denominator, low, high)) if denominator > 0 else 1.0
    return gain, float(np.mean(y - gain * x))


def late_scans(subject, prepared, values: dict) -> dict:
    """A subject's grids tried from the refined fit ``values``: ``{names: (options, refine)}`` (most have none)."""
    scans = getattr(subject, "late_scans", None)
    return scans(prepared, values) if scans is not None else {}


def refine_flags(scans: dict, late: dict) -> dict:
    """Each scanned parameter → whether the least-squares refinement moves it after its scan.

    ``scans`` and ``late`` are a subject's early and late grids (``{name or names: (options,
    refine, ...)}``); an early scan's flag stands over a late one's (a membrane's depth stays
    unrefined).
    """
    flags = {name: refine for key, (_, refine, *_) in scans.items()
             for name in (key if isinstance(key, tuple) else (key,))}
    for key, (_, refine) in late.items():
        for name in key:
            flags.setdefault(name, refine)
    return flags


class _Budget(Exception):
    """The fit used up its simulations; the best point so far is kept."""


class Problem:
    """One recording (plus an optional held-out one) prepared for repeated simulation."""

    def __init__(self, subject, recording: Recording, holdout: Recording | None):
        self.subject = subject
        self.recording = recording
        self.measured = recording.table[recording.measured].to_numpy()
        self.prepared = subject.prepare(recording)
        if holdout is None:
            blocks = np.arange(self.measured.size) * HOLDOUT_BLOCKS // self.measured.size
            held = blocks % 2 == 1
            self.fit_mask = recording.usable & ~held
            self.holdout_mask = recording.usable & held
            self.holdout = None
        else:
            self.fit_mask = recording.usable
            self.holdout = (holdout, subject.prepare(holdout), holdout.table[holdout.measured].to_numpy())
            self.holdout_mask = holdout.usable

    @property
    def holdout_t_s(self) -> np.ndarray:
        """Times of the held-out samples (of the held-out recording, or of this one's held-out blocks)."""
        recording = self.recording if self.holdout is None else self.holdout[0]
        return recording.table["t_s"].to_numpy()[self.holdout_mask]

    def simulate(self, values, mechanisms, prepared=None):
        try:
            predicted = self.subject.predict(values, mechanisms, prepared or self.prepared)
        except (ParameterError, RuntimeError, ValueError, FloatingPointError):
            return None
        return predicted if np.all(np.isfinite(predicted)) else None

    @property
    def gain_range(self):
        return getattr(self.subject, "gain_range", (1.0, 1.0))

    def _error(self, predicted, mask):
        """Residual on ``mask`` after the sensor's gain and offset (profiled out in closed form)."""
        gain, offset = calibrate(self.measured, predicted, mask, self.gain_range)
        return self.measured[mask] - gain * predicted[mask] - offset

    def fit(self, mechanisms, start: dict, max_evaluations: int | None = None, hold: bool = False) -> Model:
        """Least-squares fit of the free parameters of ``mechanisms`` from ``start``.

        ``hold``: parameters marked ``in_candidates=False`` keep their ``start`` values
        (a library mechanism's fit moves the nominal model's magnitudes, not its shape).
        A subject with ``events_from_all`` has its shape and event parameters (a puncture
        may fall in a held-out block) fitted on every usable sample first; the magnitudes
        are then refitted on the fitted samples alone, the events held. Every candidate
        shares those events, so the held-out comparison between them stays fair.
        """
        if max_evaluations is None:
            max_evaluations = getattr(self.subject, "nominal_evaluations", NOMINAL_EVALUATIONS)
        if not hold and getattr(self.subject, "events_from_all", False) and self.holdout is None:
            first = int(EVENT_SHARE * max_evaluations)
            shaped = self._fit(mechanisms, start, first, False, self.recording.usable)
            return self._fit(mechanisms, shaped.values, max_evaluations - first, True, self.fit_mask)
        return self._fit(mechanisms, start, max_evaluations, hold, self.fit_mask)

    def fit_every_sample(self, mechanisms, start: dict, max_evaluations: int, hold: bool = False) -> Model:
        """:meth:`fit` on every usable sample, held-out blocks included (the Model's held-out RMSE is then
        not out of sample)."""
        return self._fit(mechanisms, start, max_evaluations, hold, self.recording.usable)

    def _fit(self, mechanisms, start: dict, max_evaluations: int, hold: bool, mask) -> Model:
        total = max_evaluations
        free = free_parameters(self.subject, mechanisms)
        if hold:
            free = [item for item in free if getattr(item, "in_candidates", True) or item.name not in start]
        names = {item.name for item in free}
        # a scan is over one parameter or a joint grid of several (a tuple of names)
        scans = {key: scan for key, scan in self.subject.scans(self.prepared).items()
                 if set(key if isinstance(key, tuple) else (key,)) <= names}
        # late scans are tried from the refined fit (Subject.late_scans), then refined if marked so
        late = {key: scan for key, scan in late_scans(self.subject, self.prepared, {}).items()
                if set(key) <= names and not set(key) & set(start)}
        scanned = refine_flags(scans, late)
        smooth = [item for item in free if scanned.get(item.name, True)]
        fixed = {name: value for name, value in start.items() if name not in names}
        values = {item.name: float(np.clip(start.get(item.name, self.subject.initial(item.name)), item.low, item.high))
                  if not (getattr(item, "vanish", False) and start.get(item.name, 1.0) == 0.0) else 0.0
                  for item in free}
        values.update(fixed)
        evaluations = 0
        best = [np.inf, None]

        def residual(x):
            nonlocal evaluations
            if evaluations >= max_evaluations:
                raise _Budget
            evaluations += 1
            trial = dict(values, **{item.name: from_unit(item, xi) for item, xi in zip(smooth, x)})
            predicted = self.simulate(trial, mechanisms)
            if predicted is None:
                return np.full(int(mask.sum()), FAILED)
            error = self._error(predicted, mask)
            cost = float(error @ error)
            if cost < best[0]:
                best[:] = [cost, np.array(x, dtype=float)]
            return error

        def solve(point, budget):
            """Least squares from ``point``, restarted from its own result while that still helps.

            Event-driven models (punctures) make the cost rough; the trust region then
            stops early, and a restart with a fresh one goes on down the valley.
            Returns (cost, values).
            """
            nonlocal max_evaluations
            if not smooth:
                return cost(point), point
            max_evaluations = evaluations + budget
            best[:] = [np.inf, None]
            x = np.clip([to_unit(item, point[item.name]) for item in smooth], 1e-6, 1.0 - 1e-6)
            previous = np.inf
            for _ in range(RESTARTS):
                try:
                    x = least_squares(residual, x, bounds=(0.0, 1.0), diff_step=FINITE_STEP, x_scale=1.0).x
                except _Budget:
                    x = best[1] if best[1] is not None else x
                    break
                if best[0] > (1.0 - 1e-3) * previous:
                    break
                previous = best[0]
                x = best[1]
            if best[1] is not None:
                x = best[1]
            found = dict(point, **{item.name: from_unit(item, xi) for item, xi in zip(smooth, x)})
            return best[0] if best[1] is not None else cost(found), found

        def cost(trial, samples=None):
            simulated = self.simulate(trial, mechanisms)
            if simulated is None:
                return np.inf
            error = self._error(simulated, mask if samples is None else mask & samples)
            return float(error @ error)

        # Parameters that move events (a puncture depth, a delay of whole periods) have no
        # useful derivative: they are scanned first, then refined with the rest if smooth.
        # A fit that starts from fitted values scans only its new parameters.
        ranked = []  # the points of the first joint scan (a needle's events), best first, for the multi-start
        others = []  # the best points of a scan's other options, each refined apart (see below)

        def rank(group, options, samples=None):
            trials = [dict(zip(group, np.atleast_1d(option).astype(float))) for option in options]
            trials = [{name: float(np.clip(value, *_range(free, name))) for name, value in trial.items()}
                      for trial in trials]
            costs = [cost(dict(values, **trial), samples) for trial in trials]
            return [trials[i] for i in np.argsort(costs) if np.isfinite(costs[i])]

        for key, (options, _, *alternatives) in scans.items():
            group = key if isinstance(key, tuple) else (key,)
            if set(group) & set(start) or len(options) == 0:
                continue
            points = rank(group, options)
            if points:
                values.update(points[0])
            ranked = ranked or points
            # other options, (options, samples) pairs each judged on its own samples
            others += [best for other, samples in (alternatives[0] if alternatives else ())
                       for best in rank(group, other, samples)[:1]]
        scanned_values = dict(values)
        # The parameters the start does not give (a new mechanism's) get a coarse scan over
        # their range first, one at a time, so the local fit starts in the right basin. A
        # subject with ``joint_explore`` scans a mechanism's new parameters (up to two) on a
        # joint grid instead: a leak's conductance and opening pressure act only together, and
        # one at a time the scan settles on "no leak", where the opening has no gradient.
        nominal_names = {item.name for item in self.subject.free_nominal}
        nominal_names |= {item.name for name in self.subject.catalogue.nominal
                          for item in self.subject.free_mechanism.get(name, ())}
        grid_items = [item for item in smooth if item.name not in start and item.name not in scanned
                      and item.name not in nominal_names] if getattr(self.subject, "joint_explore", False) else []
        # A mechanism's further (shape) parameters, after its first JOINT_MAX, start at the
        # parameter set's value, the form's simplest member (a leak's exponent 1), and are
        # refined with the rest: the scale parameters find the basin, the shape then bends it.
        held_shape = grid_items[JOINT_MAX:]
        grid_items = grid_items[:JOINT_MAX]
        for item in smooth:
            if item.name in start or item.name in scanned or item in grid_items or item in held_shape:
                continue
            options = [values[item.name]] + [from_unit(item, x) for x in EXPLORE_UNITS]
            costs = [cost(dict(values, **{item.name: option})) for option in options]
            values[item.name] = float(options[int(np.argmin(costs))])
        grid_starts = []
        if grid_items:
            trials = [{item.name: from_unit(item, x) for item, x in zip(grid_items, point)}
                      for point in itertools.product(EXPLORE_UNITS, repeat=len(grid_items))]
            levels = [point[0] for point in itertools.product(EXPLORE_UNITS, repeat=len(grid_items))]
            # a subject may place the grid where the mechanism shows on this recording (trials may
            # move nominal values with them); levels then rank its points from small to large
            placed = getattr(self.subject, "grid_points", lambda *_: None)(values, grid_items, mechanisms,
                                                                          self.prepared)
            if placed is not None:
                trials, levels = placed
            costs = np.array([cost(dict(values, **trial)) for trial in trials])
            # Two starts: the best point with the first new parameter in the lower part of its range
            # and the best in the upper part (a small leak and a large one), neither in the basin of
            # the model without the mechanism, where the new parameters have no gradient. A
            # mechanism that is not in the recording then fits worse than the refit and just loses.
            owner = {name for name, items in self.subject.free_mechanism.items()
                     if any(item.name == grid_items[0].name for item in items)}
            without = self.simulate(values, frozenset(mechanisms) - owner)
            error = None if without is None else self._error(without, mask)
            basin = _basin(np.inf if error is None else float(error @ error))
            for upper in (False, True):
                inside = [i for i in np.argsort(costs) if (levels[i] > 0.5) == upper and np.isfinite(costs[i])
                          and _basin(costs[i]) != basin]
                if inside:
                    grid_starts.append(dict(values, **trials[inside[0]]))
        # Multi-start: the best few points of the last joint scan (or of the new parameters'
        # grid) are each refined on a share of the budget, and the best result then goes on with
        # what is left.
        starts = [values]
        if not start and getattr(self.subject, "starts", 1) > 1 and len(ranked) > 1:
            starts = [values] + [dict(values, **point) for point in ranked[1:self.subject.starts]]
        elif grid_starts:
            starts = grid_starts
        if len(starts) > 1:
            # a grid start far from the refit needs a few iterations before it shows its basin
            share = max(1, total // (2 * len(starts) if ranked else len(starts) + 1))
            results = [solve(point, share) for point in starts]
            _, values = min(results, key=lambda result: result[0])
        elif grid_starts:
            values = grid_starts[0]
        found, values = solve(values, max(1, total - evaluations))
        # Another kind of start (a contact law fitted to the recording rather than the parameter
        # set's) is refined on a budget of its own and replaces the fit only for LATE_NATS of
        # evidence: at one speed both may draw the recording, and the set's form is kept then.
        for other in others:
            kept = values
            values = dict(scanned_values, **other)  # the residual reads the values it does not refine from here
            other_cost, other_values = solve(values, total)
            if other_cost < found - LATE_NATS * self._nats_scale(kept, mechanisms, mask):
                found, values = other_cost, other_values
            else:
                values = kept
        moved = False
        for key, (options, _) in late_scans(self.subject, self.prepared, values).items() if late else ():
            if key not in late:
                continue
            trials = [{name: float(np.clip(value, *_range(free, name))) for name, value in zip(key, option)}
                      for option in options]
            costs = [cost(dict(values, **trial)) for trial in trials]
            if costs and min(costs) < found - LATE_NATS * self._nats_scale(values, mechanisms, mask):
                found = min(costs)
                values = dict(values, **trials[int(np.argmin(costs))])
                moved = True
        if moved:  # the smooth parameters follow the late scans' values
            _, values = solve(values, max(1, int(LATE_SHARE * total)))
        return self._model(frozenset(mechanisms), values, evaluations)

    def _nats_scale(self, values, mechanisms, mask) -> float:
        """Squared error per nat of evidence, 2σ²(1+ρ)/(1−ρ), of the residual of ``values`` on ``mask``."""
        predicted = self.simulate(values, mechanisms)
        if predicted is None:
            return 0.0
        sigma, rho = noise_model(self._error(predicted, mask))
        return 2.0 * sigma**2 * (1.0 + rho) / (1.0 - rho)

    def model_of(self, mechanisms, values) -> Model:
        """The model of ``mechanisms`` at ``values``, as a fit would report it, without fitting."""
        return self._model(frozenset(mechanisms), values, 0)

    def _model(self, mechanisms, values, evaluations) -> Model:
        predicted = self.simulate(values, mechanisms)
        if predicted is None:
            raise ParameterError(f"the model with {sorted(mechanisms) or 'no mechanisms'} cannot simulate this "
                                 "recording with its fitted parameters")
        gain, offset = calibrate(self.measured, predicted, self.fit_mask, self.gain_range)
        prediction = gain * predicted + offset
        rmse_fit = float(np.sqrt(np.mean((self.measured - prediction)[self.fit_mask] ** 2)))
        if self.holdout is None:
            held = (self.measured - prediction)[self.holdout_mask]
        else:
            recording, prepared, measured = self.holdout
            other = self.simulate(values, mechanisms, prepared)
            if other is None:
                held = np.full(int(self.holdout_mask.sum()), np.inf)
            else:  # the held-out recording has its own sensor zero (same sensor, same gain)
                error = (measured - gain * other)[self.holdout_mask]
                held = error - np.mean(error)
        rmse_holdout = float(np.sqrt(np.mean(held**2)))
        return Model(mechanisms, values, offset, prediction, rmse_fit, rmse_holdout, held, evaluations, gain)


def _basin(cost: float) -> float:
    """Costs within :data:`DISTINCT_COST` of each other fall in one bin: one basin of the fit."""
    return float(np.round(np.log(max(cost, 1e-300)) / DISTINCT_COST)) if np.isfinite(cost) else np.inf


def _range(free, name):
    item = next(item for item in free if item.name == name)
    return item.low, item.high
