"""One simulate interface: a table of inputs with a recording's columns in, the measured column out."""

import numpy as np
import pandas as pd
import pytest

from bio2haptic.actuator import damper
from bio2haptic.actuator.plant import ActuatorModel
from bio2haptic.diagnose import subject_for
from bio2haptic.kinds import KINDS
from kernel.simulation import SimulationResult
from kernel.validation import ParameterError
from tissue_models.infusion import InfusionModel
from tissue_models.needle import NeedleModel, NeedleMotion
from tissue_models.schedules import FlowSchedule


def test_infusion_inputs_give_the_models_sensor_pressure():
    subject = subject_for("infusion")
    t = np.linspace(0.0, 1200.0, 241)
    flow = np.where(t < 600.0, 1e-10, 0.0)
    result = subject.simulate(pd.DataFrame({"t_s": t, "Q_m3_s": flow}))
    direct = InfusionModel(subject.parameters).solve(FlowSchedule.from_series(t, flow), t).measured_pressure_Pa
    assert isinstance(result, SimulationResult)
    assert np.max(np.abs(result["p_Pa"] - direct)) < 0.02 * direct.max()  # a coarser grid than the default
    permeable = subject.simulate(pd.DataFrame({"t_s": t, "Q_m3_s": flow}), {"permeability_m2": 3e-17})
    assert permeable["p_Pa"].max() < 0.95 * result["p_Pa"].max()  # a more permeable tissue: lower pressure


def test_needle_inputs_give_the_models_force():
    subject = subject_for("needle")
    motion = NeedleMotion.standard(depth_m=10e-3, speed_m_s=2e-3, hold_s=2.0)
    result = subject.simulate(pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m})).to_pandas()
    direct = NeedleModel(subject.parameters).simulate(motion).measured_force_N
    assert list(result.columns) == ["t_s", "F_N"]
    assert np.max(np.abs(result["F_N"].to_numpy() - direct)) < 0.01 * np.max(np.abs(direct))


def test_actuator_inputs_give_the_noise_free_sensor_reading():
    subject = subject_for("actuator")
    t = np.arange(0.0, 2.0, 1e-3)
    alpha = 0.5 + 0.4 * np.sin(2.0 * np.pi * t)
    result = subject.simulate(pd.DataFrame({"t_s": t, "alpha": alpha, "omega_rad_s": np.ones_like(t)}))
    direct = ActuatorModel(subject.parameters, mechanisms=KINDS["actuator"].catalogue().nominal).simulate(
        alpha, 1.0, seed=None).T_Nmm
    assert np.allclose(result["T_Nmm"], direct, rtol=0.0, atol=1e-6 * np.max(direct))


def test_damper_inputs_give_the_bingham_force_with_its_mechanisms():
    subject = subject_for("damper")
    t = np.linspace(0.0, 2.0, 2001)
    table = pd.DataFrame({"t_s": t, "u_V": np.full_like(t, 1.0), "x_m": 0.01 * np.sin(2.0 * np.pi * t)})
    x, v = damper.kinematics(table)
    for mechanisms in ((), ("hysteresis", "field_lag")):
        result = subject.simulate(table, mechanisms=mechanisms)
        assert np.allclose(result["F_N"], damper.damper_force(subject.parameters, mechanisms, t, table["u_V"], x, v))


def test_bad_inputs_are_named():
    with pytest.raises(ParameterError, match=r"infusion inputs need column\(s\) \['Q_m3_s'\]"):
        subject_for("infusion").simulate(pd.DataFrame({"t_s": [0.0, 1.0], "z_m": [0.0, 1.0]}))
    with pytest.raises(ParameterError, match="unknown damper mechanism"):
        subject_for("damper").simulate(pd.DataFrame({"t_s": np.arange(20.0), "u_V": 1.0, "x_m": 0.0}),
                                       mechanisms={"stiction"})
