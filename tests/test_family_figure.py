"""The family figure: members along the input they differ in, each plateau with its peak visible."""

from types import SimpleNamespace

import numpy as np
from matplotlib.colors import to_rgba

from bio2haptic.family_axis import FamilyAxis
from bio2haptic.perception import Thresholds, discriminability_check
from bio2haptic.plots import draw_family


def member(name, plateau_Nmm):
    t = np.linspace(0.0, 60.0, 601)
    torque = 20.0 + (plateau_Nmm - 20.0) * (1.0 - np.exp(-t / 2.0))
    run = SimpleNamespace(t_s=t, T_ref_Nmm=torque, T_Nmm=torque + 0.5)
    return SimpleNamespace(case=SimpleNamespace(name=name), closed_loop=run, report={"plateau_Nmm": plateau_Nmm})


def test_members_sit_at_their_values_and_each_peak_shows_above_its_plateau():
    flows = (5e-11, 1e-10, 1.5e-10)
    renderings = [member(name, level) for name, level in zip(("low", "medium", "high"), (144.0, 157.0, 164.0))]
    check = discriminability_check([r.case.name for r in renderings],
                                   [r.report["plateau_Nmm"] for r in renderings], Thresholds())
    axis = FamilyAxis("flow.Q_peak_m3_s", "peak flow Q [m³/s]", flows, False, "only the flow differs")
    figure = draw_family(renderings, check, axis)
    figure.canvas.draw()  # tick labels and the offset are set on drawing
    left, right = figure.axes
    # ticks at the members' own values, written out: no '1e-10' offset for the reader to apply
    assert [label.get_text() for label in right.get_xticklabels()] == ["5e-11", "1e-10", "1.5e-10"]
    assert right.xaxis.get_offset_text().get_text() == ""
    legend = [text.get_text() for text in right.get_legend().get_texts()]
    assert {"plateau", "peak of the reference", "plateau ± 1 JND"} <= set(legend)
    plateau_dots, peak_crosses = right.collections[-2], right.collections[-1]
    assert peak_crosses.get_zorder() > plateau_dots.get_zorder()  # an infusion's peak is its plateau: on top
    assert tuple(peak_crosses.get_facecolor()[0]) == to_rgba("k")
    assert "rendered torque (knob model), thin" in [text.get_text() for text in left.get_legend().get_texts()]
