"""What the render and family figures are laid out along: zoom windows and the family's x axis.

Checked on the functions that decide the layout, not on pixels.
"""

import dataclasses

import numpy as np
import pytest

from bio2haptic.cases import load_case
from bio2haptic.family_axis import family_axis
from bio2haptic.plots import zoom_windows


def _phases(*runs):
    """A 1 kHz phase array from (name, duration_s) runs, with its time axis."""
    phase = np.concatenate([[name] * int(round(duration * 1000)) for name, duration in runs]).astype(object)
    return np.arange(phase.size) / 1000.0, phase


def test_a_procedures_insertion_and_retraction_get_zoom_windows():
    t, phase = _phases(("contact", 1.5), ("puncture", 0.35), ("insertion", 8.0), ("infusion", 120.0),
                       ("relaxation", 120.0), ("hold", 1.0), ("retraction", 11.0))
    windows = zoom_windows(t, phase)
    assert len(windows) == 2
    (begin, end), (begin2, end2) = windows
    assert begin == 0.0 and 9.85 < end < 11.0  # contact to insertion's end (9.85 s), padded by 10 %
    assert 248.0 < begin2 < 249.85 and end2 == pytest.approx(t[-1])  # hold and retraction
    assert end < 20.0 and begin2 > 240.0  # the long infusion and relaxation are not zoomed


@pytest.mark.parametrize("runs", [
    [("infusion", 30.0), ("relaxation", 30.0)],  # two long phases: legible as they are
    [("approach", 1.0), ("contact", 1.4), ("puncture", 0.35), ("insertion", 5.7), ("hold", 5.0),
     ("retraction", 8.5)],  # a needle profile: one lone short puncture, a spike
    [("contact", 1.0), ("puncture", 1.0)],  # every phase short of nothing long
])
def test_legible_phase_layouts_get_no_zoom(runs):
    assert zoom_windows(*_phases(*runs)) == []


def test_the_full_procedure_case_zooms_on_its_needle_events():
    from bio2haptic.tissue import tissue_signal, torque_reference

    reference = torque_reference(load_case("full_procedure"), tissue_signal(load_case("full_procedure")))
    windows = zoom_windows(reference.t_s, reference.phase)
    zoomed = {str(p) for begin, end in windows
              for p in reference.phase[(reference.t_s >= begin) & (reference.t_s <= end)]}
    assert len(windows) == 2
    assert {"puncture", "insertion", "hold", "retraction"} <= zoomed
    assert sum(end - begin for begin, end in windows) < 0.15 * reference.t_s[-1]


def test_the_paper_family_is_plotted_against_the_flow():
    axis = family_axis([load_case(name) for name in ("infusion_low", "infusion_medium", "infusion_high")])
    assert axis.key == "flow.Q_peak_m3_s" and "Q" in axis.label and "m³/s" in axis.label
    assert axis.values == pytest.approx((5e-11, 1e-10, 1.5e-10)) and not axis.log  # a factor 3: linear


def test_a_permeability_sweep_over_decades_gets_a_log_axis():
    base = load_case("infusion_medium")
    members = [dataclasses.replace(base, name=f"k{i}", overrides={"permeability_m2": kappa})
               for i, kappa in enumerate((1e-17, 1e-16, 1e-15))]
    axis = family_axis(members)
    assert axis.key == "infusion.permeability_m2" and "κ" in axis.label
    assert axis.values == pytest.approx((1e-17, 1e-16, 1e-15)) and axis.log


def test_a_parameter_set_that_differs_in_one_value_is_found():
    axis = family_axis([load_case("cannula_small"), load_case("cannula_large")])
    assert axis.key == "infusion.cavity_radius_m" and axis.values == pytest.approx((2.5e-4, 1e-3))


@pytest.mark.parametrize("names, why", [
    (("needle_slow", "needle_fast"), "2 inputs differ"),  # speed and depth
    (("infusion_medium", "infusion_high_flow_backflow"), "inputs differ"),  # Q and the program's shape
    (("infusion_medium", "needle_fast"), "inputs differ"),  # not even the same model
])
def test_members_that_differ_in_several_inputs_are_plotted_by_name(names, why):
    axis = family_axis([load_case(name) for name in names])
    assert axis.key is None and axis.values is None and axis.label == "case" and why in axis.reason


def test_a_non_numeric_difference_or_none_falls_back_to_names():
    base = load_case("infusion_medium")
    other = dataclasses.replace(base, name="other", mechanisms=("backflow",))
    assert "not a number" in family_axis([base, other]).reason
    assert "no input differs" in family_axis([base, dataclasses.replace(base, name="twin")]).reason
