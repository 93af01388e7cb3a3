"""Perceptual checks of an interactive session: will the hand feel what the tissue does?

- **puncture felt** (needle): the torque at the shaft drops by at least one JND within 5 ms of
  each rupture;
- **pressure rise felt** (syringe): while the plunger is pushed, the shaft torque rises by at
  least one JND over its level at the start of the push;
- **backflow give-way felt** (syringe, backflow on): once the track opens, the torque the same
  hand motion meets is lower than with the track sealed (the model without ``backflow``
  replayed on the recorded knob motion) by at least one JND;
- **fidelity** (both): where the knob can render the tissue (moving, resisting), the rendered
  torque stays within one JND of the command (:func:`bio2haptic.perception.fidelity_check`).

JND 12.7 % of torque (Jandura & Srinivasan 1994; :class:`bio2haptic.perception.Thresholds`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..perception import Feature, Thresholds, feature_check, fidelity_check

PUNCTURE_WINDOW_S = 5e-3  # the puncture must be felt within 5 ms of the rupture
JND = Thresholds().torque_jnd


def puncture_check(table: pd.DataFrame, jnd: float = JND, window_s: float = PUNCTURE_WINDOW_S) -> dict:
    """Is each rupture felt: does the torque at the shaft (what the hand feels) drop by ≥ 1 JND within ``window_s``?

    The torque before is the shaft torque's magnitude in the period of the rupture (the duty
    falls from that period on, the field a little later); the torque after the smallest
    magnitude within ``window_s`` after it. JND 12.7 % (Jandura & Srinivasan 1994).
    """
    t, torque = table["t_s"].to_numpy(), np.abs(table["T_shaft_Nmm"].to_numpy())
    events = []
    for index in np.flatnonzero(table["ruptured_layer"].to_numpy() > 0.5):
        before = float(torque[index - 1]) if index > 0 else float(torque[index])
        window = (t > t[index]) & (t <= t[index] + window_s + 1e-12)
        after = float(torque[window].min()) if window.any() else before
        drop = (before - after) / before if before > 0 else 0.0
        later = np.flatnonzero((t > t[index]) & (torque <= before * (1.0 - jnd)))
        events.append({"t_s": float(t[index]), "z_m": float(table["z_m"].iloc[index]), "before_Nmm": before,
                       "after_min_Nmm": after, "relative_drop": drop, "jnd_steps": drop / jnd,
                       "time_to_1_jnd_s": float(t[later[0]] - t[index]) if later.size else None,
                       "felt": bool(drop >= jnd)})
    status = "fail" if not events or not all(event["felt"] for event in events) else "pass"
    message = ("no rupture happened" if not events else
               "; ".join(f"rupture at {event['t_s']:.3f} s: {100 * event['relative_drop']:.1f} % drop "
                         f"({event['jnd_steps']:.2f} JND) within {1e3 * window_s:g} ms, 1 JND after "
                         + (f"{1e3 * event['time_to_1_jnd_s']:.0f} ms" if event["time_to_1_jnd_s"] is not None
                            else "never") for event in events))
    return {"name": "puncture felt", "status": status, "message": message, "jnd": jnd, "window_s": window_s,
            "events": events}


def pressure_rise_check(table: pd.DataFrame) -> dict:
    """Does the torque at the shaft rise by ≥ 1 JND while the plunger is pushed (phase infusion or backflow)?"""
    pushing = table["phase"].isin(["infusion", "backflow"]).to_numpy() & (table["Q_m3_s"].to_numpy() > 0)
    if not pushing.any():
        return {"name": "pressure rise felt", "status": "fail", "message": "the plunger was never pushed"}
    t, torque = table["t_s"].to_numpy(), np.abs(table["T_shaft_Nmm"].to_numpy())
    first, peak = np.flatnonzero(pushing)[0], np.flatnonzero(pushing)[np.argmax(torque[pushing])]
    check = feature_check(Feature("pressure rise", float(t[first]), float(torque[first]), float(torque[peak]),
                                  float(t[peak] - t[first])), Thresholds())
    return {"name": "pressure rise felt", "status": check.status, "message": check.message, **check.values}


def give_way_check(table: pd.DataFrame, sealed_reference_Nmm: np.ndarray | None) -> dict:
    """Is the track's opening felt: the reference with the track open vs sealed, on the same knob motion."""
    name = "backflow give-way felt"
    if sealed_reference_Nmm is None:
        return {"name": name, "status": "not applicable", "message": "the case has no backflow mechanism"}
    open_track = (table["phase"] == "backflow").to_numpy()
    if not open_track.any():
        return {"name": name, "status": "warn", "message": "the track never opened (push faster or further)"}
    rendered = table["T_ref_Nmm"].to_numpy()
    relative = (sealed_reference_Nmm - rendered) / np.maximum(rendered, 1e-9)
    index = np.flatnonzero(open_track)[np.argmax(relative[open_track])]
    t = table["t_s"].to_numpy()
    status = "pass" if relative[index] >= JND else "fail"
    return {"name": name, "status": status,
            "message": f"track open from {t[open_track][0]:.2f} s; at {t[index]:.2f} s the sealed track would give "
                       f"{sealed_reference_Nmm[index]:.1f} N mm, the open one {rendered[index]:.1f} N mm: "
                       f"{100 * relative[index]:.1f} % = {relative[index] / JND:.2f} JND",
            "opened_s": float(t[open_track][0]), "t_s": float(t[index]),
            "sealed_Nmm": float(sealed_reference_Nmm[index]), "open_Nmm": float(rendered[index]),
            "relative_change": float(relative[index]), "jnd_steps": float(relative[index] / JND)}


def rendering_fidelity(table: pd.DataFrame) -> dict:
    """Fidelity where the knob can render the tissue: moving and the tissue resisting the motion."""
    renderable = (table["feedback_gated"].to_numpy() < 0.5) & (table["unrenderable"].to_numpy() < 0.5)
    if not renderable.any():
        return {"name": "fidelity where renderable", "status": "fail", "message": "the knob never moved"}
    check = fidelity_check(table["T_cmd_Nmm"].to_numpy()[renderable],
                           np.abs(table["T_shaft_Nmm"].to_numpy()[renderable]), Thresholds())
    return {"name": "fidelity where renderable", "status": check.status, "message": check.message,
            "samples": int(renderable.sum()), **check.values}
