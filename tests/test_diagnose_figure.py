"""The diagnosis figure in the needle's own view: F-t with the phases, F-z by phase, held-out parts shaded."""

import numpy as np
import pandas as pd

from bio2haptic.diagnose.engine import Diagnosis
from bio2haptic.diagnose.fit import Model
from bio2haptic.diagnose.report import draw_diagnosis
from tissue_models.needle import NeedleModel, NeedleMotion, load_needle_parameters


def needle_diagnosis():
    motion = NeedleMotion.standard(depth_m=10e-3, speed_m_s=4e-3, hold_s=1.0, dt_s=5e-3)
    result = NeedleModel(load_needle_parameters("needle_brain").values).simulate(motion, engine="compiled")
    held_out = (np.arange(motion.t_s.size) // 200) % 3 == 1
    table = pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m, "F_N": result.force_N})
    baseline = Model(frozenset(), {}, 0.0, result.force_N, 0.0, 0.0, np.zeros(held_out.sum()), 1)
    return Diagnosis(kind="needle", verdict="none", baseline=baseline, candidates=[], improved=None, mismatch=[],
                     remaining=[], explanation="", t_s=motion.t_s, measured=result.force_N, phase=result.phase,
                     seconds=0.0, recording=table, held_out=held_out), result


def labels(axis):
    return [text.get_text() for text in axis.get_legend().get_texts()]


def test_the_figure_shows_the_phases_and_the_held_out_blocks_in_time_and_depth():
    d, result = needle_diagnosis()
    figure = draw_diagnosis(d)
    top, residual, view = figure.axes
    phases = list(dict.fromkeys(result.phase))
    assert {"contact", "puncture", "insertion", "hold", "retraction"} <= set(phases)
    assert [f"phase: {name}" for name in phases] == [label for label in labels(top) if label.startswith("phase")]
    assert "held out of the fits" in labels(residual)
    # the phase strip (the top 6 % of the axis) lies above the data, not over the peak
    low, high = top.get_ylim()
    assert d.measured.max() < low + 0.94 * (high - low)
    assert view.get_xlabel() == "depth z [m]"
    assert "recording, held out" in labels(view)
    # every fitted sample is drawn once, in its phase's colour; the held-out ones once, grey
    drawn = {line.get_label(): line.get_xdata().size for line in view.get_lines()}
    assert sum(n for label, n in drawn.items() if label.startswith("recording")) == d.t_s.size
    assert drawn["recording, held out"] == d.held_out.sum()
    assert np.allclose(view.get_lines()[phases.index("puncture")].get_xdata(),
                       d.recording["z_m"][(result.phase == "puncture") & ~d.held_out])


def test_phase_colours_differ_from_the_models_and_the_held_out_grey():
    from matplotlib.colors import to_rgba

    from bio2haptic.diagnose.report import MAX_PHASES, _phase_colours

    phases = [f"phase {i}" for i in range(MAX_PHASES)]
    colours = _phase_colours(phases)
    taken = {to_rgba("tab:blue"), to_rgba("tab:red"), to_rgba("tab:gray")}
    assert len(set(colours.values())) == MAX_PHASES
    assert not taken & {tuple(c) for c in colours.values()}
    assert _phase_colours(phases + ["one too many"]) == {}
