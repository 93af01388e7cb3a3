"""A second membrane that dimples further than the depth scan's 1 mm: the grid about its rupture point."""

import numpy as np
import pandas as pd
import pytest

from bio2haptic.diagnose.engine import diagnose
from bio2haptic.diagnose.needle_events import MEMBRANE, late_grids
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for
from tissue_models.needle import NeedleModel, NeedleMotion


def test_the_membrane_grid_keeps_the_rupture_point_and_varies_the_dimpling():
    values = {MEMBRANE[0]: 9e-3, MEMBRANE[1]: 0.03, MEMBRANE[2]: 0.03 / 1e-3**2}  # ruptures at 10 mm
    options, refine = late_grids(np.arange(0.0, 1.0, 1e-3), values)[MEMBRANE]
    assert not refine  # the early scans' flags stand: the depth is not refined
    ruptures = [depth + np.sqrt(force / a2) for depth, force, a2 in options]
    assert ruptures == pytest.approx([10e-3] * len(options), abs=1e-12)
    assert {round(np.sqrt(force / a2), 6) for _, force, a2 in options} >= {0.0003, 0.001, 0.005}
    assert late_grids(np.arange(0.0, 1.0, 1e-3), {})[MEMBRANE][0] == []  # no membrane fitted: nothing to vary


def test_membrane_options_outside_the_ranges_are_left_out_not_clipped():
    """Clipped to its range, a force or stiffness would move the rupture point the grid holds."""
    values = {MEMBRANE[0]: 9e-3, MEMBRANE[1]: 4.0, MEMBRANE[2]: 4.0 / 1e-3**2}  # 4 N: x1.4 and x2 exceed 5 N
    options, _ = late_grids(np.arange(0.0, 1.0, 1e-3), values)[MEMBRANE]
    assert options and max(force for _, force, _ in options) <= 5.0
    assert max(a2 for _, _, a2 in options) <= 1e7
    ruptures = [depth + np.sqrt(force / a2) for depth, force, a2 in options]
    assert ruptures == pytest.approx([10e-3] * len(options), abs=1e-12)


def _recording(subject, speed_m_s, rng):
    motion = NeedleMotion.standard(depth_m=17e-3, speed_m_s=speed_m_s, hold_s=1.0, dt_s=5e-3)
    force = NeedleModel(subject.parameters, mechanisms=subject.base | {"extra_membrane"}).simulate(motion)
    noisy = force.measured_force_N + rng.normal(0.0, 0.002, motion.t_s.size)
    return check_recording(pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m, "F_N": noisy}), "needle")


def test_a_membrane_that_dimples_further_than_the_depth_scan_is_fitted_with_its_own_dimpling():
    """The set's second membrane: surface at 10 mm, 4 mm of dimpling before it ruptures at 40 mN.

    Fitted at 2 mm/s, held out at 3 mm/s. The depth scan's 1 mm dimpling placed the surface
    at 12.75 mm; the refinement cannot move a depth and a stiffness together, so the fit kept
    1.0 mm of dimpling (held-out RMSE 0.77 of the refit's). The grid about the rupture point
    reaches 2 mm (0.67).
    """
    subject = subject_for("needle")
    rng = np.random.default_rng(5)
    recording, held_out = _recording(subject, 2e-3, rng), _recording(subject, 3e-3, rng)
    d = diagnose(subject, recording, holdout=held_out)
    assert d.verdict == "extra_membrane", [(sorted(c.model.mechanisms), c.evidence_nats) for c in d.candidates]
    depth, rupture_force, a2 = (d.improved.values[name] for name in MEMBRANE)
    dimpling = np.sqrt(rupture_force / a2)
    assert dimpling >= 1.5e-3
    p = subject.parameters  # the recordings' membrane
    true_rupture_m = p.extra_membrane_depth_m + np.sqrt(p.extra_membrane_rupture_force_N / p.extra_membrane_stiffness_a2_N_m2)
    assert depth + dimpling == pytest.approx(true_rupture_m, abs=0.5e-3)
    assert d.improved.rmse_holdout < 0.7 * d.baseline.rmse_holdout
