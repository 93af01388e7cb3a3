"""Which of the mechanisms that win on held-out data the verdict names.

Several library forms can stand in for one another over a recording: bulk creep for the
line's compliance, for a settling drift (docs/diagnosis.md, "Forms that stand in for each
other"). Two rules decide between the winners:

1. **Polish the contenders** (:func:`polish`). A candidate's fit spends most of its budget
   on a coarse scan of its new parameters and short least-squares runs from two grid points,
   with the nominal model's parameters free as well. The winners' order can then be one of
   convergence, not of physics: on blind case 1022 (line compliance at SNR 4) the
   line-compliance candidate reached 15.5 Pa, its true parameters give 9.8 Pa, and bulk
   creep won at 13.2 Pa. A lone winner left short of its optimum makes a second mechanism
   look needed (case 1028: creep at SNR 8, named with a drift that only finished the
   creep's fit). So the best :data:`CONTENDERS` winners are each fitted further, from their
   own optimum, before they are compared and before any pair is tried. A subject asks for
   this with ``polish_winners`` (the infusion subject; the other kinds' benchmarks were not
   re-measured with it).
2. **A further form must earn its place** (:func:`preferred`). A family's further forms
   (``Mechanism(family=...)``, e.g. ``bulk_viscoelasticity`` of ``tissue_viscoelasticity``)
   widen what the library can fit. A further form is named only when its held-out evidence
   exceeds that of every winning first form by the evidence threshold itself (the one
   calibrated for a mechanism against the nominal model): a difference below it is one the
   recording does not resolve, and the verdict keeps the form the library started from.
"""

from __future__ import annotations

CONTENDERS = 3  # winning candidates fitted further before they are compared


def polish(problem, fitted: list, accepted: list, budget: int, say=lambda message: None) -> list:
    """``fitted`` with the best :data:`CONTENDERS` of ``accepted`` (Candidates) fitted further.

    Each is refitted from its own values with ``budget`` more simulations (no scan: every
    parameter starts where the first fit left it); the better of the two fits is kept.
    """
    best = [candidate.model for candidate in accepted[:CONTENDERS]]
    polished = []
    for model in fitted:
        if any(model is item for item in best):
            say(f"fitting {', '.join(sorted(model.mechanisms))} further")
            again = problem.fit(model.mechanisms, model.values, budget, hold=True)
            model = min(model, again, key=lambda item: item.rmse_fit)
        polished.append(model)
    return polished


def is_further_form(subject, model, nominal) -> bool:
    """Whether ``model`` adds a family's further form (a mechanism whose family is another's name)."""
    return any(subject.catalogue.family(name) != name for name in model.mechanisms - nominal)


def preferred(subject, accepted: list, nominal, threshold_nats: float):
    """The candidate the verdict names among ``accepted`` (Candidates, best evidence first).

    The best, unless it adds a further form and a winning first form comes within
    ``threshold_nats`` of its evidence: then the best of those first forms.
    """
    best = accepted[0]
    if not is_further_form(subject, best.model, nominal):
        return best
    close = [candidate for candidate in accepted[1:] if not is_further_form(subject, candidate.model, nominal)
             and best.evidence_nats - candidate.evidence_nats < threshold_nats]
    return close[0] if close else best
