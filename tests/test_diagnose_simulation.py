"""The shortcuts a diagnosis takes to simulate long recordings fast give the model's own answer."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from bio2haptic.actuator.plant import ActuatorModel, ParameterisedPlant
from bio2haptic.diagnose.recording import averaged, check_recording
from bio2haptic.diagnose.needle_events import simulation_samples
from bio2haptic.diagnose.subjects import ActuatorSubject, InfusionSubject, NeedleSubject
from tissue_models.infusion import DEFAULT_MECHANISMS, InfusionModel
from tissue_models.needle import NeedleModel, NeedleMotion
from tissue_models.schedules import FlowSchedule
from kernel.validation import ParameterError


def test_a_still_needle_is_simulated_on_few_samples_with_the_full_answer():
    subject = NeedleSubject()
    motion = NeedleMotion.standard(depth_m=18e-3, speed_m_s=1.5e-3, hold_s=200.0, dt_s=1e-2)
    readings = np.random.default_rng(0).normal(0.0, 1e-3, motion.t_s.size)  # only the inputs matter here
    table = pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m, "F_N": readings})
    prepared = subject.prepare(check_recording(table, "needle"))
    kept = simulation_samples(motion.t_s, motion.z_m, subject.parameters.stick_speed_m_s)
    assert kept.size < 0.3 * motion.t_s.size  # the hold is most of the recording
    for mechanisms in (subject.base, subject.base | {"tissue_relaxation"}, subject.base | {"extra_membrane"}):
        full = NeedleModel(subject.parameters, mechanisms=mechanisms).simulate(motion).measured_force_N
        thinned = subject.predict({}, mechanisms, prepared)
        # exact where the needle moves; interpolated along closed-form relaxation where it is still
        # (5 uN of 47 mN here, far below a force sensor's noise)
        assert np.max(np.abs(thinned - full)) < 1e-4 * np.max(np.abs(full))


def test_a_fast_infusion_recording_is_solved_at_fewer_times_with_the_full_answer():
    """10 Hz for 10 minutes, pump on from the start and off at 300 s: solved every 0.5 s and densely
    for 5 s after the start and the stop, PCHIP between, for each form the library adds."""
    subject = InfusionSubject()
    t = np.arange(0.0, 600.0, 0.1)
    schedule = FlowSchedule.constant(1e-10, 300.0, 300.0)
    table = pd.DataFrame({"t_s": t, "Q_m3_s": schedule.flow_at(t), "p_Pa": np.random.default_rng(0).normal(0.0, 10.0, t.size)})
    prepared = subject.prepare(check_recording(table, "infusion"))
    assert prepared["solved"].size < 0.25 * t.size
    for extra in ((), ("tissue_viscoelasticity",), ("backflow",), ("line_compliance",)):
        mechanisms = DEFAULT_MECHANISMS | set(extra)
        full = InfusionModel(subject.parameters, mechanisms=mechanisms, n_cells=subject.cells).solve(
            prepared["schedule"], prepared["t"], rtol=1e-5, atol_Pa=1e-2).measured_pressure_Pa
        assert np.max(np.abs(subject.predict({}, mechanisms, prepared) - full)) < 1.0  # Pa, of ~2.4 kPa


def test_a_slow_infusion_recording_is_solved_at_every_sample():
    t = np.arange(0.0, 1200.0, 1.0)  # as the blind benchmarks' recordings (1 s and 2 s)
    table = pd.DataFrame({"t_s": t, "Q_m3_s": np.where(t < 600.0, 1e-10, 0.0), "p_Pa": np.random.default_rng(0).normal(0.0, 10.0, t.size)})
    assert InfusionSubject().prepare(check_recording(table, "infusion"))["solved"].size == t.size


def test_parameterised_plant_reproduces_the_model_for_any_values():
    subject = ActuatorSubject()
    mechanisms = subject.base | {"rate_dependent_hysteresis", "field_lag"}
    names = ("hysteresis_share", "hysteresis_rate_time_s", "eddy_time_s", "seal_torque_Nmm")
    plant = ParameterisedPlant(subject.parameters, names, 2e-3, mechanisms)
    t = np.arange(0.0, 4.0, 2e-3)
    alpha = np.clip(0.5 + 0.4 * np.sin(2 * np.pi * 0.7 * t), 0.0, 1.0)
    for values in ({}, {"hysteresis_share": 0.4, "hysteresis_rate_time_s": 0.2, "eddy_time_s": 0.02,
                        "seal_torque_Nmm": 9.0}):
        model = ActuatorModel(dataclasses.replace(subject.parameters, **values), dt_s=2e-3, mechanisms=mechanisms)
        expected = model.simulate(alpha, seed=None).T_Nmm
        np.testing.assert_allclose(plant.sensor_Nmm(values, alpha, np.ones_like(t)), expected, rtol=1e-9, atol=1e-9)
    with pytest.raises(ParameterError, match="hysteresis share"):
        plant.sensor_Nmm({"hysteresis_share": 1.5}, alpha, np.ones_like(t))
    with pytest.raises(ParameterError, match="compiled into this plant"):
        plant.sensor_Nmm({"coil_inductance_H": 0.1}, alpha, np.ones_like(t))
    with pytest.raises(ParameterError, match=r"duty alpha \[-\] must lie in \[0, 1\], got 1.5"):
        plant.sensor_Nmm({}, np.full(10, 1.5), np.ones(10))


def test_a_recorded_duty_out_of_range_is_refused():
    t = np.arange(0.0, 2.0, 5e-3)
    table = pd.DataFrame({"t_s": t, "alpha": np.where(t > 1.0, 1.5, 0.5), "T_Nmm": 50.0 + np.sin(t)})
    with pytest.raises(ParameterError, match=r"duty alpha \[-\] must lie in \[0, 1\], got 1.5"):
        ActuatorSubject().prepare(check_recording(table, "actuator"))


def test_a_fractional_sensor_delay_shifts_the_reading():
    subject = ActuatorSubject()
    t = np.arange(0.0, 3.0, 5e-3)
    alpha = np.clip(0.5 + 0.4 * np.sin(2 * np.pi * 1.1 * t), 0.0, 1.0)
    readings = np.random.default_rng(0).normal(50.0, 1.0, t.size)  # only the inputs matter here
    prepared = subject.prepare(check_recording(pd.DataFrame({"t_s": t, "alpha": alpha, "T_Nmm": readings}),
                                               "actuator"))
    plain = subject.predict({}, subject.base, prepared)
    delayed = subject.predict({"sensor_delay_s": 7.5e-3}, subject.base | {"sensor_delay"}, prepared)
    np.testing.assert_allclose(delayed, np.interp(t - 7.5e-3, t, plain))


def test_a_dense_actuator_recording_is_averaged_and_still_matches_its_model():
    subject = ActuatorSubject()
    t = np.arange(0.0, 60.0, 1e-3)
    alpha = np.clip(0.5 + 0.35 * np.sin(2 * np.pi * 0.2 * t) + 0.1 * np.sin(2 * np.pi * 1.3 * t), 0.0, 1.0)
    mechanisms = subject.base | {"hysteresis"}
    torque = ActuatorModel(subject.parameters, mechanisms=mechanisms).simulate(alpha, seed=None).T_Nmm
    recording = check_recording(pd.DataFrame({"t_s": t, "alpha": alpha, "T_Nmm": torque}), "actuator")
    coarse = averaged(recording, 6000)
    assert len(coarse.table) == 6000 and coarse.block_samples == 10
    assert "averaged over blocks of 10 samples" in coarse.warnings[-1]
    np.testing.assert_allclose(coarse.table["t_s"].to_numpy()[:2], [4.5e-3, 14.5e-3])
    predicted = subject.predict({}, mechanisms, subject.prepare(coarse))[10:]
    measured = coarse.table["T_Nmm"].to_numpy()[10:]  # after the switch-on, which one block cannot resolve
    # the 10 ms simulation of the 1 kHz truth: under the sensor's 0.8 N mm noise
    assert np.sqrt(np.mean((predicted - measured) ** 2)) < 0.7
    assert averaged(recording, len(t)) is recording
