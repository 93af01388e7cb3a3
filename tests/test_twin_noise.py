"""The torque transducer's bridge noise ahead of its filter, and the baselines' anti-windup on the slew limit."""

import dataclasses
import math

import numpy as np
import pytest

from bio2haptic.actuator.parameters import load_actuator_parameters
from bio2haptic.actuator.plant import DEFAULT_MECHANISMS, ActuatorModel
from bio2haptic.control import baselines
from bio2haptic.control.hhc import load_hhc_parameters
from kernel.ops import PythonMath

SAMPLES = 20_000


@pytest.fixture(scope="module")
def knob():
    return dataclasses.replace(load_actuator_parameters().values, sensor_bandwidth_Hz=75.0, sensor_noise_Nmm=0.0,
                               sensor_resolution_Nmm=1e-6, transducer_noise_Nmm=2.0)


def noise_of(model):
    duty = np.full(SAMPLES, 0.4)
    return model.simulate(duty, seed=11).T_Nmm[2000:] - model.simulate(duty, seed=None).T_Nmm[2000:]


def test_bridge_noise_has_its_rms_after_the_filter_and_the_filters_correlation(knob):
    noise = noise_of(ActuatorModel(knob, mechanisms=DEFAULT_MECHANISMS | {"transducer_noise"}))
    assert np.std(noise) == pytest.approx(2.0, rel=0.08)
    # a first-order filter x <- a x + (1 - a) w of white w: lag-1 autocorrelation a = exp(-2 pi f_c dt)
    lag1 = np.corrcoef(noise[:-1], noise[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-2 * math.pi * 75.0 * 1e-3), abs=0.03)
    # the readout noise after the filter is white: lag-1 correlation near 0
    white = noise_of(ActuatorModel(dataclasses.replace(knob, sensor_noise_Nmm=2.0), mechanisms=DEFAULT_MECHANISMS))
    assert abs(np.corrcoef(white[:-1], white[1:])[0, 1]) < 0.03 and np.std(white) == pytest.approx(2.0, rel=0.05)


def test_bridge_noise_off_or_at_zero_leaves_the_reading_alone(knob):
    duty = np.full(3000, 0.4)
    plain = ActuatorModel(knob).simulate(duty, seed=5).T_Nmm
    silent = dataclasses.replace(knob, transducer_noise_Nmm=0.0)
    on = ActuatorModel(silent, mechanisms=DEFAULT_MECHANISMS | {"transducer_noise"}).simulate(duty, seed=5).T_Nmm
    np.testing.assert_allclose(on, plain, rtol=0, atol=1e-12)


def test_the_baselines_integral_holds_only_while_the_slew_limit_holds_the_command():
    p = load_hhc_parameters().values
    state = baselines.initial_state(p)
    state[0] = state[1] = 10.0
    for slew in (False, True):
        gains = baselines.PIDGains(2e-3, 0.05, slew_anti_windup=slew)
        # a 200 N mm error asks for 0.4 duty at once; the slew limit allows 0.02 a sample
        new_state, outputs = baselines.pid_step(state, (210.0, 10.0), p, gains, None, PythonMath)
        assert outputs[0] == pytest.approx(p.slew_rate_per_s * p.sample_time_s)
        assert (new_state[baselines.STATE.index("integral_Nmm")] == 0.0) is slew
        # a small error the slew step covers: both integrate
        new_state, _ = baselines.pid_step(state, (12.0, 10.0), p, gains, None, PythonMath)
        assert new_state[baselines.STATE.index("integral_Nmm")] > 0.0


def test_ziegler_nichols_reaction_curve_rules():
    from bio2haptic.tuning import StepModel, simc_gains, ziegler_nichols_gains

    model = StepModel(400.0, 0.06, 0.006)
    pid, pi = ziegler_nichols_gains("pid", model), ziegler_nichols_gains("ffpi", model)
    assert pid.proportional_per_Nmm == pytest.approx(1.2 * 0.06 / (400.0 * 0.006))
    assert (pid.integral_time_s, pid.derivative_time_s) == pytest.approx((0.012, 0.003))
    assert pi.proportional_per_Nmm == pytest.approx(0.9 * 0.06 / (400.0 * 0.006))
    assert pi.integral_time_s == pytest.approx(0.02) and pi.derivative_time_s == 0.0
    # the classical rule is the more aggressive one: 2.4 times SIMC's gain (tau_c = theta) and a quarter of its Ti (8 theta here)
    simc = simc_gains("pid", model)
    assert pid.proportional_per_Nmm / simc.proportional_per_Nmm == pytest.approx(2.4)
    assert pid.integral_time_s / simc.integral_time_s == pytest.approx(0.25)


def test_table3_passes_the_anti_windup_choice_to_both_baselines():
    from bio2haptic import table3
    from bio2haptic.actuator.plant import load_actuator_model

    plant = load_actuator_model("mrf_knob_calibrated")
    for choice in (False, True):
        gains = table3.baseline_gains(plant, None, None, "ziegler-nichols", slew_anti_windup=choice)
        assert {g.slew_anti_windup for g in gains.values()} == {choice}
    with pytest.raises(ValueError, match="tuning must be one of"):
        table3.baseline_gains(plant, None, None, "by hand")


@pytest.mark.parametrize("table, message", [
    ("[baselines]\npid_tau_c_over_theta = 0.7\nffpi_tau_c_over_theta = 50.0\nslew_anti_windup = true\n", "ffpi_tau_c"),
    ("[baselines]\npid_tau_c_over_theta = 0.7\nslew_anti_windup = true\n", "must hold exactly"),
    ("[baselines]\npid_tau_c_over_theta = 0.7\nffpi_tau_c_over_theta = 0.6\nslew_anti_windup = 1\n", "true or false"),
])
def test_a_bad_baselines_table_fails_table3_with_one_line(tmp_path, table, message):
    import subprocess
    import sys
    from pathlib import Path

    from bio2haptic.actuator.parameters import ACTUATOR_SETS, load_baseline_setup

    root = Path(__file__).resolve().parents[1]
    bad = tmp_path / "bad.toml"
    bad.write_text(table + ACTUATOR_SETS.resolve("mrf_knob").read_text())
    with pytest.raises(Exception, match=message):
        load_baseline_setup(bad)
    done = subprocess.run([sys.executable, str(root / "benchmarks" / "table3.py"), "--actuator", str(bad)],
                          capture_output=True, text=True, cwd=root, env={"PYTHONPATH": str(root), "PATH": ""},
                          timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert len(done.stderr.strip().splitlines()) == 1 and message in done.stderr


def test_the_calibrated_set_names_how_the_rigs_baselines_were_run():
    from bio2haptic.actuator.parameters import load_actuator_parameters, load_baseline_setup

    setup = load_baseline_setup("mrf_knob_calibrated")
    assert setup["slew_anti_windup"] is True and set(setup["closed_loop_factors"]) == {"pid", "ffpi"}
    assert load_baseline_setup("mrf_knob") == {}
    load_actuator_parameters("mrf_knob_calibrated")  # the [baselines] table is no plant value
