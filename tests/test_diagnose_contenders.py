"""Choosing among winning mechanisms: contenders fitted further, a further form against the first forms."""

import numpy as np

from bio2haptic.diagnose.contenders import CONTENDERS, polish, preferred
from bio2haptic.diagnose.engine import EVIDENCE_NATS
from bio2haptic.diagnose.fit import Model
from bio2haptic.diagnose.results import Candidate
from bio2haptic.diagnose.subjects import subject_for
from tissue_models.infusion import DEFAULT_MECHANISMS

NOMINAL = frozenset(DEFAULT_MECHANISMS)


def model(mechanism, rmse_fit=1.0):
    return Model(NOMINAL | {mechanism}, {}, 0.0, np.zeros(3), rmse_fit, rmse_fit, np.zeros(3), 0)


def ranked(*pairs):
    """Accepted candidates, best evidence first, from (mechanism, evidence [nats]) pairs."""
    return [Candidate(model(name), evidence, True) for name, evidence in sorted(pairs, key=lambda p: -p[1])]


def test_a_further_form_within_the_threshold_of_a_first_form_gives_way():
    subject = subject_for("infusion")
    # blind case 1021 (line compliance, SNR 2): bulk creep 104.7 nats, line compliance 104.1
    chosen = preferred(subject, ranked(("bulk_viscoelasticity", 104.7), ("line_compliance", 104.1),
                                       ("backflow", 48.2)), NOMINAL, EVIDENCE_NATS)
    assert chosen.model.mechanisms - NOMINAL == {"line_compliance"}
    # the first forms rank among themselves by evidence: the best one within the threshold
    chosen = preferred(subject, ranked(("bulk_viscoelasticity", 110.0), ("backflow", 105.0),
                                       ("line_compliance", 100.0)), NOMINAL, EVIDENCE_NATS)
    assert chosen.model.mechanisms - NOMINAL == {"backflow"}


def test_a_further_form_that_wins_by_the_threshold_is_named():
    subject = subject_for("infusion")
    chosen = preferred(subject, ranked(("bulk_viscoelasticity", 100.0 + EVIDENCE_NATS + 0.1),
                                       ("line_compliance", 100.0)), NOMINAL, EVIDENCE_NATS)
    assert chosen.model.mechanisms - NOMINAL == {"bulk_viscoelasticity"}
    alone = ranked(("bulk_viscoelasticity", 50.0))
    assert preferred(subject, alone, NOMINAL, EVIDENCE_NATS) is alone[0]
    # a first form on top stays, however close a further form comes
    top = ranked(("line_compliance", 100.0), ("bulk_viscoelasticity", 99.0))
    assert preferred(subject, top, NOMINAL, EVIDENCE_NATS) is top[0]


class CountingProblem:
    """Records the fits asked for; the further fit improves on every model by a known amount."""

    def __init__(self, better_by):
        self.calls, self.better_by = [], better_by

    def fit(self, mechanisms, start, budget, hold=False):
        self.calls.append((mechanisms, budget, hold))
        (name,) = mechanisms - NOMINAL
        return model(name, rmse_fit=1.0 - self.better_by)


def test_only_the_best_contenders_are_fitted_further_and_never_worse():
    names = ["backflow", "line_compliance", "tissue_viscoelasticity", "bulk_viscoelasticity", "sensor_drift"]
    fitted = [model(name) for name in names]
    accepted = [Candidate(fitted[i], 100.0 - i, True) for i in (3, 1, 0, 4)]  # four win, bulk best
    problem = CountingProblem(better_by=0.2)
    polished = polish(problem, fitted, accepted, 120)
    assert len(problem.calls) == CONTENDERS == 3
    assert {next(iter(m - NOMINAL)) for m, _, _ in problem.calls} == {"bulk_viscoelasticity", "line_compliance",
                                                                      "backflow"}
    assert all(budget == 120 and hold for _, budget, hold in problem.calls)
    assert [m.rmse_fit for m in polished] == [0.8, 0.8, 1.0, 0.8, 1.0]  # in fitted's order
    worse = polish(CountingProblem(better_by=-0.5), fitted, accepted, 120)
    assert all(new is old for new, old in zip(worse, fitted))  # a worse further fit is not kept
