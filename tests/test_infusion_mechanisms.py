"""The optional infusion mechanisms: line compliance, backflow, tissue viscoelasticity (wall or bulk), sensor drift."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from kernel.validation import ParameterError
from tissue_models.infusion import CATALOGUE, DEFAULT_MECHANISMS, InfusionModel
from tissue_models.schedules import FlowSchedule

FLOW = 1e-10


def with_(*names):
    return DEFAULT_MECHANISMS | set(names)


def test_nominal_model_has_none_of_the_optional_mechanisms():
    assert DEFAULT_MECHANISMS == {"strain_dependent_permeability", "cavity_compliance"}


def test_line_compliance_delays_the_rise_and_adds_the_line_drop_at_steady_state(white_matter):
    schedule = FlowSchedule.constant(FLOW, 1e10)
    nominal = InfusionModel(white_matter).solve(schedule, [5.0, 1e10])
    lined = InfusionModel(white_matter, mechanisms=with_("line_compliance")).solve(schedule, [5.0, 1e10])
    assert lined.tip_pressure_Pa[0] < 0.7 * nominal.tip_pressure_Pa[0]  # the line fills first (0.53 here)
    np.testing.assert_allclose(lined.tip_pressure_Pa[1], nominal.tip_pressure_Pa[1], rtol=1e-4)
    np.testing.assert_allclose(lined.measured_pressure_Pa[1] - lined.tip_pressure_Pa[1],
                               FLOW * white_matter.line_resistance_Pa_s_m3, rtol=1e-3)  # Poiseuille drop


def test_backflow_caps_the_plateau_at_the_steady_balance(white_matter):
    p = white_matter
    model = InfusionModel(p, mechanisms=with_("backflow"))
    tip = model.solve(FlowSchedule.constant(FLOW, 1e10), [1e10]).tip_pressure_Pa[0]
    geometric = 4 * math.pi * p.permeability_m2 / p.fluid_viscosity_Pa_s / (1 / p.cavity_radius_m - 1 / p.outer_radius_m)

    def balance(pressure):
        kirchhoff = p.aggregate_modulus_Pa / p.strain_coefficient_M * math.expm1(
            p.strain_coefficient_M * pressure / p.aggregate_modulus_Pa)
        excess, width = pressure - p.backflow_opening_Pa, 50.0
        leak = p.backflow_conductance_m3_Pa_s * (max(excess, 0.0) + width * math.log1p(math.exp(-abs(excess) / width)))
        return geometric * kirchhoff + leak - FLOW

    np.testing.assert_allclose(tip, brentq(balance, 1.0, 1e4), rtol=1e-2)
    nominal = InfusionModel(p).solve(FlowSchedule.constant(FLOW, 1e10), [1e10]).tip_pressure_Pa[0]
    assert tip < nominal - 20.0  # diverting 9 % of the flow lowers the log-compressed plateau by about 30 Pa


def test_backflow_below_its_opening_pressure_changes_nothing(white_matter):
    closed = dataclasses.replace(white_matter, backflow_opening_Pa=1e5)
    schedule = FlowSchedule.constant(FLOW, 600.0, 600.0)
    a = InfusionModel(closed, mechanisms=with_("backflow")).solve(schedule)
    b = InfusionModel(closed).solve(schedule)
    np.testing.assert_allclose(a.tip_pressure_Pa, b.tip_pressure_Pa, rtol=1e-6, atol=1e-6)
    assert a.backflow_volume_m3[-1] < 1e-12 * a.infused_volume_m3[-1]


def test_sensor_drift_is_offset_plus_linear_drift(white_matter):
    drifting = dataclasses.replace(white_matter, sensor_offset_Pa=120.0, sensor_drift_Pa_s=0.05)
    result = InfusionModel(drifting, mechanisms=with_("sensor_drift")).solve(FlowSchedule.constant(FLOW, 100.0))
    np.testing.assert_allclose(result.measured_pressure_Pa, result.tip_pressure_Pa + 120.0 + 0.05 * result.t_s)


def test_volume_is_conserved_with_every_mechanism(white_matter):
    schedule = FlowSchedule.from_program([(300.0, 0.0, 3 * FLOW), (900.0, 3 * FLOW, 3 * FLOW), (900.0, 0.0, 0.0)])
    result = InfusionModel(white_matter, mechanisms=with_("line_compliance", "backflow", "tissue_viscoelasticity",
                                                                  "sensor_drift")).solve(schedule)
    stored = (result.tissue_volume_m3 + result.cavity_volume_m3 + result.line_volume_m3 + result.outflow_volume_m3
              + result.backflow_volume_m3)
    np.testing.assert_allclose(stored, result.infused_volume_m3, rtol=0, atol=1e-3 * result.infused_volume_m3[-1])
    assert result.backflow_volume_m3[-1] > 0.01 * result.infused_volume_m3[-1]  # the track did open


def test_online_step_with_line_and_backflow_converges_to_the_batch_solution(white_matter):
    model = InfusionModel(white_matter, mechanisms=with_("line_compliance", "backflow"), n_cells=60)
    schedule = FlowSchedule.constant(3 * FLOW, 60.0)
    reference = model.solve(schedule, [60.0], rtol=1e-9, atol_Pa=1e-8).tip_pressure_Pa[-1]
    errors = []
    for dt in (1.0, 0.25):
        state = model.initial_state()
        for _ in range(int(round(60.0 / dt))):
            state, tip = model.step(state, 3 * FLOW, dt)
        errors.append(abs(tip - reference))
    assert errors[1] < 0.35 * errors[0]


def test_tissue_viscoelasticity_creeps_like_a_kelvin_voigt_element(white_matter):
    """Creep slows the rise, leaves the steady state alone, and then holds C_creep·p."""
    schedule = FlowSchedule.constant(FLOW, 1e10)
    nominal = InfusionModel(white_matter).solve(schedule, [20.0, 1e10])
    model = InfusionModel(white_matter, mechanisms=with_("tissue_viscoelasticity"))
    creeping = model.solve(schedule, [20.0, 1e10])
    assert creeping.tip_pressure_Pa[0] < 0.97 * nominal.tip_pressure_Pa[0]
    np.testing.assert_allclose(creeping.tip_pressure_Pa[1], nominal.tip_pressure_Pa[1], rtol=1e-4)
    elastic = model.cavity_compliance_m3_Pa * creeping.tip_pressure_Pa[1]
    stored = creeping.cavity_volume_m3[1] - elastic
    np.testing.assert_allclose(stored, model.creep_compliance_m3_Pa * creeping.tip_pressure_Pa[1], rtol=1e-4)


def test_bulk_viscoelasticity_settles_where_the_total_strain_sets_the_permeability(white_matter):
    """At rest the creep strain is f·p/H, so κ = κ0·exp(M(1+f)p/H): the Kirchhoff steady state with M(1+f)."""
    p = white_matter
    schedule = FlowSchedule.constant(FLOW, 1e10)
    nominal = InfusionModel(p).solve(schedule, [1e10]).tip_pressure_Pa[0]
    creeping = InfusionModel(p, mechanisms=with_("bulk_viscoelasticity")).solve(schedule, [1e10]).tip_pressure_Pa[0]
    linear = FLOW * p.fluid_viscosity_Pa_s / (4 * math.pi * p.permeability_m2) * (1 / p.cavity_radius_m
                                                                                   - 1 / p.outer_radius_m)
    total_M = p.strain_coefficient_M * (1 + p.viscoelastic_fraction)
    closed = p.aggregate_modulus_Pa / total_M * math.log1p(total_M * linear / p.aggregate_modulus_Pa)
    np.testing.assert_allclose(creeping, closed, rtol=0.02)
    assert creeping < 0.9 * nominal  # the creep opens the tissue: the pressure sinks at constant flow


def test_bulk_viscoelasticity_conserves_volume_and_is_one_form_of_the_creep(white_matter):
    schedule = FlowSchedule.from_program([(300.0, 0.0, 3 * FLOW), (900.0, 3 * FLOW, 3 * FLOW), (900.0, 0.0, 0.0)])
    result = InfusionModel(white_matter, mechanisms=with_("bulk_viscoelasticity", "line_compliance"),
                           n_cells=60).solve(schedule)
    stored = (result.tissue_volume_m3 + result.cavity_volume_m3 + result.line_volume_m3 + result.outflow_volume_m3
              + result.backflow_volume_m3)
    np.testing.assert_allclose(stored, result.infused_volume_m3, rtol=0, atol=1e-3 * result.infused_volume_m3[-1])
    with pytest.raises(ParameterError, match="two forms of one creep"):
        InfusionModel(white_matter, mechanisms=with_("bulk_viscoelasticity", "tissue_viscoelasticity"))
    with pytest.raises(ParameterError, match=r"creep fraction \[-\] > 0"):
        InfusionModel(dataclasses.replace(white_matter, viscoelastic_fraction=0.0),
                      mechanisms=with_("bulk_viscoelasticity"))
    assert CATALOGUE.family("bulk_viscoelasticity") == "tissue_viscoelasticity"
    assert CATALOGUE.family("backflow") == "backflow"
    assert "(a form of `tissue_viscoelasticity`)" in CATALOGUE.markdown()


def test_sensor_drift_settles_after_its_time(white_matter):
    drifting = dataclasses.replace(white_matter, sensor_offset_Pa=10.0, sensor_drift_Pa_s=0.5, sensor_drift_time_s=50.0)
    result = InfusionModel(drifting, mechanisms=with_("sensor_drift")).solve(FlowSchedule.constant(FLOW, 600.0))
    drift = result.measured_pressure_Pa - result.tip_pressure_Pa - 10.0
    np.testing.assert_allclose(drift, 25.0 * (1 - np.exp(-result.t_s / 50.0)), atol=1e-9)
    assert drift[-1] == pytest.approx(25.0, rel=1e-5)  # s·τ: settled


def test_a_program_that_starts_with_the_pump_off_is_the_same_program_later(white_matter):
    """A recorded series with a pump-off lead-in: the integrator must not step over the whole program."""
    t = np.arange(0.0, 801.0, 2.0)
    lead_in = FlowSchedule.from_series(t, np.where((t >= 100.0) & (t < 500.0), FLOW, 0.0))
    at_once = FlowSchedule.from_series(t[:351], np.where((t[:351] >= 2.0) & (t[:351] < 402.0), FLOW, 0.0))
    model = InfusionModel(white_matter, n_cells=60)
    late = model.solve(lead_in, t).tip_pressure_Pa
    early = model.solve(at_once, t[:351]).tip_pressure_Pa
    assert late[t < 98.0].max() == 0.0
    np.testing.assert_allclose(late[(t >= 98.0)][:351], early, rtol=1e-3, atol=1.0)
    assert late.max() > 1000.0  # Pa: the infusion shows
