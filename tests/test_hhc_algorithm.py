"""The HHC step against Algorithm 1 computed by hand on simple tables."""

import pytest

from bio2haptic.control import hhc
from bio2haptic.control.tables import HHCTables
from kernel.ops import PythonMath

# linear backbone alpha = (T - 8.25)/300; constant compensation curves 0.01 and 0.03 at 100 and 1000 N mm/s
TABLES = HHCTables([8.25, 308.25], [0.0, 1.0], [100.0, 1000.0], [0.0, 1.0], [[0.01, 0.01], [0.03, 0.03]])


@pytest.fixture(scope="module")
def table2():
    return hhc.load_hhc_parameters().values


def outputs_dict(outputs):
    return dict(zip(hhc.OUTPUTS, outputs))


def test_first_sample_of_a_step_by_hand(table2):
    state, outputs = hhc.hhc_step(hhc.initial_state(table2), (200.0, 150.0), table2, TABLES, PythonMath)
    out = outputs_dict(outputs)
    reference_f = 8.25 + (1e-3 / 3e-3) * (200.0 - 8.25)  # filter, Ts/(Tf + Ts) = 1/3
    measured_f = 8.25 + (150.0 - 8.25) / 3.0
    alpha_ff = (reference_f - 8.25) / 300.0  # span 1: the inverse backbone at T_ref,f
    error = reference_f - measured_f
    integral = 1e-3 / 0.18 * error
    alpha_fb = 1.76e-3 * (error + integral)
    assert out["alpha_ff"] == pytest.approx(alpha_ff, rel=1e-12)
    assert out["branch"] == 1.0 and out["alpha_hys"] == pytest.approx(0.03)  # rate 63917 N mm/s: the top curve
    assert out["error_Nmm"] == pytest.approx(error, rel=1e-12)
    assert out["alpha_fb"] == pytest.approx(alpha_fb, rel=1e-12)
    assert out["alpha_smc"] == 0.0  # |dT| = 63.9 > kappa_T * eps_T = 6: gate closed
    unsaturated = 0.66 * alpha_ff + 1.60 * 0.03 + alpha_fb
    assert unsaturated > 0.02 and out["alpha"] == pytest.approx(0.02)  # slew limit 20 /s * 1 ms
    assert out["flag_saturated"] == 1.0 and out["span"] == 1.0  # no learning on a transient


def test_plateau_span_learning_and_sliding_mode_by_hand(table2):
    state = hhc.initial_state(table2)
    for _ in range(2000):
        state, outputs = hhc.hhc_step(state, (200.0, 190.0), table2, TABLES, PythonMath)
    out = outputs_dict(outputs)
    # g_inst = (190 - 8.25)/(200 - 8.25) = 0.948 is clipped to g_min = 0.95; the gate opens once
    # |dT_ref,f| <= 0.05 N mm, after k0 = 18 samples: g = 0.95 + 0.05 * (1 - 1e-3)^(2000 - k0)
    assert out["span"] == pytest.approx(0.95 + 0.05 * 0.999 ** (2000 - 18), abs=2e-4)
    assert out["alpha_smc"] == pytest.approx(2e-3)  # sigma = 5*10 + 0 -> sat(10) = 1 -> K_s
    assert out["alpha_hys"] == pytest.approx(0.01)  # rising branch kept, rate ~0: the bottom curve
    span_used = (out["span"] - 1e-3 * 0.95) / (1 - 1e-3)  # the feedforward uses g_ff,k, before this update
    assert out["alpha_ff"] == pytest.approx(((200.0 - 8.25) / span_used) / 300.0, rel=1e-9)


def test_falling_step_flips_the_branch_and_the_compensation(table2):
    state = hhc.initial_state(table2)
    for reference in [250.0] * 300 + [60.0] * 3:
        state, outputs = hhc.hhc_step(state, (reference, reference), table2, TABLES, PythonMath)
    out = outputs_dict(outputs)
    assert out["branch"] == -1.0 and out["alpha_hys"] == pytest.approx(-0.03)


def test_integral_holds_while_the_duty_sits_at_its_bound(table2):
    state = hhc.initial_state(table2)
    integrals = []
    for _ in range(3000):  # the knob cannot follow: the measurement stays at 0
        state, outputs = hhc.hhc_step(state, (300.0, 0.0), table2, TABLES, PythonMath)
        integrals.append(state[hhc.STATE.index("integral_Nmm")])
    assert outputs[0] == 1.0
    first_at_bound = next(i for i, _ in enumerate(integrals) if i > 0 and integrals[i] == integrals[i - 1])
    assert integrals[-1] == integrals[first_at_bound]  # no windup
    assert integrals[-1] < 1.0 / 1.76e-3
