"""Identification of the HHC tables, the controllers' safety, and the closed loop."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bio2haptic.actuator.parameters import load_actuator_parameters
from bio2haptic.actuator.plant import ActuatorModel
from bio2haptic.control import baselines, hhc
from bio2haptic.control.tables import HHCTables
from bio2haptic.identify import identify_tables, model_sweeps
from bio2haptic.loop import ClosedLoop, make_controller
from kernel.ops import PythonMath
from kernel.validation import ParameterError

GAINS = baselines.PIDGains(2e-3, 0.1, 0.005)


@pytest.fixture(scope="module")
def plant():
    return ActuatorModel(load_actuator_parameters().values)


@pytest.fixture(scope="module")
def tables(plant):
    return identify_tables(model_sweeps(plant), torque_min_Nmm=8.25, source="model")


@pytest.fixture(scope="module")
def table2():
    return hhc.load_hhc_parameters().values


def test_identified_backbone_matches_the_static_curve(plant, tables):
    levels = np.linspace(0.05, 0.95, 10)
    run = plant.simulate(np.repeat(levels, 400), seed=None)
    static = run.T_true_Nmm.reshape(10, 400)[:, -1]
    backbone = np.interp(levels, tables.backbone_alpha, tables.backbone_torque_Nmm)
    np.testing.assert_allclose(backbone, static, atol=6.0)  # within the half loop width of the slow sweep


def test_rate_breakpoints_are_the_papers(tables):
    np.testing.assert_allclose(tables.rates_Nmm_s, [92.31, 461.55, 923.10], rtol=0.01)
    assert np.all(np.diff(tables.compensation_h.mean(axis=1)) > 0)  # faster sweeps need more compensation


def test_tables_round_trip_through_toml(tables, tmp_path):
    path = tmp_path / "tables.toml"
    path.write_text(tables.to_toml())
    again = HHCTables.from_toml(path)
    for name in ("backbone_torque_Nmm", "backbone_alpha", "rates_Nmm_s", "compensation_alpha", "compensation_h"):
        np.testing.assert_array_equal(getattr(again, name), getattr(tables, name), err_msg=name)  # bit for bit
    assert again.source == tables.source and again.compensation_h.shape == tables.compensation_h.shape
    quoted = dataclasses.replace(tables, source='bench "B", run 3\\sweeps')  # quotes, a comma, a backslash
    path.write_text(quoted.to_toml())
    assert HHCTables.from_toml(path).source == 'bench "B", run 3\\sweeps'


@pytest.mark.parametrize("torque, alpha, words", [
    ([10.0, 5.0, 20.0], [0.0, 0.5, 1.0], "strictly increasing"),
    ([10.0, 20.0, 30.0], [0.0, 0.6, 0.5], "non-decreasing"),
    ([10.0, 20.0, float("nan")], [0.0, 0.5, 1.0], "finite"),
    ([10.0, 20.0], [0.0, 0.5, 1.0], "2 torques but 3 duties"),
])
def test_malformed_tables_are_refused(torque, alpha, words):
    with pytest.raises(ParameterError, match=words):
        HHCTables(torque, alpha, [100.0], [0.0, 1.0], [[0.0, 0.0]])


def test_hhc_holds_a_plateau_within_two_newton_millimetres(plant, tables, table2):
    loop = ClosedLoop(make_controller("hhc", table2, tables), plant)
    result = loop.simulate(np.full(3000, 150.0), seed=1)
    settled = result[result.t_s > 2.0]
    assert abs(settled.T_true_Nmm.mean() - 150.0) < 2.0
    assert settled.alpha.between(0.0, 1.0).all()


@pytest.mark.parametrize("name", ["hhc", "ffpi", "pid"])
def test_compiled_and_plain_closed_loops_agree_in_duty(plant, tables, table2, name):
    loop = ClosedLoop(make_controller(name, table2, tables, GAINS), plant)
    t = np.arange(0.0, 1.5, 1e-3)
    reference = np.where(t % 1.0 < 0.5, 60.0, 220.0)
    fast, plain = loop.simulate(reference, seed=2), loop.simulate(reference, seed=2, engine="python")
    np.testing.assert_allclose(fast.alpha, plain.alpha, rtol=0, atol=1e-9)


anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e4, 1e4))


@pytest.mark.parametrize("name", ["hhc", "ffpi", "pid"])
@settings(max_examples=60, deadline=None)
@given(inputs=st.lists(st.tuples(anything, anything), min_size=1, max_size=30))
def test_controller_command_is_always_finite_and_bounded(name, inputs):
    parameters = hhc.load_hhc_parameters().values
    tables = HHCTables([8.25, 100.0, 302.0], [0.0, 0.4, 1.0], [92.31, 923.1], [0.0, 0.5, 1.0],
                       [[0.0, 0.01, 0.0], [0.0, 0.03, 0.0]])
    controller = make_controller(name, parameters, tables, GAINS)
    state = list(controller.initial_state)
    previous = state[:]
    for reference, measured in inputs:
        state, outputs = controller.step(state, (reference, measured), PythonMath)
        alpha = outputs[0]
        assert math.isfinite(alpha) and parameters.alpha_min <= alpha <= parameters.alpha_max
        assert all(math.isfinite(value) for value in state)
        if not (math.isfinite(reference) and math.isfinite(measured)):
            assert state == previous  # invalid input: everything held, including the command
        previous = state[:]


def test_controllers_need_their_tables_and_gains(table2, tables):
    with pytest.raises(ParameterError, match="needs identified HHC tables"):
        make_controller("hhc", table2)
    with pytest.raises(ParameterError, match="needs PID gains"):
        make_controller("pid", table2, tables)
    with pytest.raises(ParameterError, match="controller must be one of"):
        make_controller("lqr", table2, tables)


def test_compiled_loop_agrees_and_warms_up_the_coil(plant, tables, table2):
    loop = ClosedLoop(make_controller("hhc", table2, tables), plant)
    t = np.arange(0.0, 2.0, 1e-3)
    reference = 150.0 + 100.0 * np.sin(2 * np.pi * 0.5 * t)
    np.testing.assert_allclose(loop.simulate(reference, engine="compiled").alpha,
                               loop.simulate(reference, engine="python").alpha, rtol=0, atol=1e-9)
    state = loop.initial_state(1.0)
    rng = np.random.default_rng(0)
    columns = list(loop.columns)
    housing, coil = [], []
    for minute in range(5):
        t = minute * 60.0 + np.arange(0.0, 60.0, 1e-3)
        inputs = np.vstack([150.0 + 100.0 * np.sin(2 * np.pi * 0.5 * t), np.ones(t.size), rng.standard_normal(t.size)])
        outputs, state = loop.compiled.run(state, inputs)
        housing.append(outputs[columns.index("housing_C"), -1])
        coil.append(outputs[columns.index("coil_C"), -1])
        span = outputs[columns.index("span")]
        assert np.all((span >= table2.span_min) & (span <= table2.span_max))
    ambient = plant.parameters.ambient_temperature_C
    assert np.all(np.diff(housing) > 0) and housing[0] > ambient
    assert all(c > h for c, h in zip(coil, housing))  # heat flows from the coil to the housing


def test_tuning_lowers_the_training_error(plant, tables, table2):
    from bio2haptic.tuning import tune
    result = tune("pid", plant, table2, tables, max_evaluations=12)
    assert result.training_rmse_Nmm < result.start_rmse_Nmm
    assert result.evaluations <= 14
