"""Bad physical input fails with a message naming quantity, unit, value and range."""

import dataclasses
import math

import numpy as np
import pytest

from tissue_models.infusion import InfusionModel
from kernel.validation import ParameterError
from tissue_models.schedules import FlowSchedule


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("permeability_m2", -1e-17, ["permeability", "m^2", "-1e-17"]),
        ("permeability_m2", 0.0, ["permeability", "m^2", "[1e-21, 1e-15]"]),
        ("permeability_m2", math.nan, ["permeability", "finite"]),
        ("permeability_m2", 1e-11, ["mm^2", "hydraulic conductivity"]),  # 1e-17 m² typed in mm²
        ("permeability_m2", 1.4e-14, ["hydraulic conductivity"]),  # kappa/mu of white matter typed as kappa
        ("youngs_modulus_Pa", "1900", ["youngs_modulus_Pa", "number"]),  # a quoted TOML value
        ("fluid_viscosity_Pa_s", 0.7, ["viscosity", "Pa s", "0.7"]),  # mPa·s typed as Pa·s
        ("youngs_modulus_Pa", 3.0, ["Young", "Pa", "kPa"]),  # kPa typed as Pa
        ("youngs_modulus_Pa", math.inf, ["Young", "finite"]),
        ("poisson_ratio", 0.5, ["Poisson", "(0, 0.5)"]),
        ("poisson_ratio", 0.0, ["Poisson"]),
        ("cavity_radius_m", 0.5, ["cavity radius", "m", "1 mm = 1e-3 m"]),  # mm typed as m
        ("cavity_radius_m", -1e-3, ["cavity radius"]),
        ("outer_radius_m", 0.6e-3, ["outer radius", "m"]),
        ("strain_coefficient_M", -1.0, ["strain coefficient"]),
    ],
)
def test_bad_parameter_is_named(white_matter, field, value, words):
    with pytest.raises(ParameterError) as error:
        dataclasses.replace(white_matter, **{field: value})
    for word in words:
        assert word in str(error.value)


@pytest.mark.parametrize("flow", [-1e-10, math.nan, math.inf, 5.0])
def test_bad_flow_rate(flow):
    with pytest.raises(ParameterError, match=r"flow rate Q \[m\^3/s\]"):
        FlowSchedule.constant(flow, 600.0)


@pytest.mark.parametrize("flow", [-1e-10, 5.0])
def test_an_infusion_flow_out_of_range_is_reported_against_the_range_it_accepts(flow):
    with pytest.raises(ParameterError, match=r"is outside the accepted range \(0, 1e-08\]"):  # 0 is refused too
        FlowSchedule.constant(flow, 600.0)


def test_zero_flow_is_refused_for_an_infusion():
    with pytest.raises(ParameterError, match="must be positive"):
        FlowSchedule.constant(0.0, 600.0)


def test_schedule_must_increase_in_time():
    with pytest.raises(ParameterError, match=r"strictly increasing.*index 2"):
        FlowSchedule.from_series([0.0, 10.0, 5.0], [1e-10, 1e-10, 0.0])
    with pytest.raises(ParameterError, match="non-decreasing"):
        FlowSchedule(np.array([0.0, 10.0, 5.0]), np.array([1e-10, 1e-10, 0.0]))
    with pytest.raises(ParameterError, match="start at 0"):
        FlowSchedule.from_series([1.0, 10.0], [1e-10, 1e-10])


def test_unknown_mechanism_and_law(white_matter):
    with pytest.raises(ParameterError, match="osmosis"):
        InfusionModel(white_matter, mechanisms={"osmosis"})
    with pytest.raises(ParameterError, match="permeability law"):
        InfusionModel(white_matter, permeability_law="darcy")


def test_step_rejects_bad_time_step(white_matter):
    model = InfusionModel(white_matter, n_cells=20)
    with pytest.raises(ParameterError, match=r"time step dt \[s\]"):
        model.step(model.initial_state(), 1e-10, -1e-3)


def test_output_times_must_be_finite_and_inside_the_program(white_matter):
    model = InfusionModel(white_matter, n_cells=20)
    schedule = FlowSchedule.constant(1e-10, 10.0)
    for times in ([0.0, math.nan], [0.0, 20.0], [5.0, 1.0]):
        with pytest.raises(ParameterError, match="output times"):
            model.solve(schedule, times)


def test_mechanisms_must_be_a_collection_of_names(white_matter):
    with pytest.raises(ParameterError, match="collection of names"):
        InfusionModel(white_matter, mechanisms="cavity_compliance")


@pytest.mark.parametrize("keyword, value", [("n_cells", 4.7), ("n_cells", 2), ("stretching", math.nan),
                                            ("stretching", -1.0)])
def test_bad_grid_is_named(white_matter, keyword, value):
    with pytest.raises(ParameterError, match="grid"):
        InfusionModel(white_matter, **{keyword: value})


def test_step_rejects_a_state_of_another_model(white_matter):
    small, large = InfusionModel(white_matter, n_cells=20), InfusionModel(white_matter, n_cells=40)
    with pytest.raises(ParameterError, match="initial_state"):
        large.step(small.initial_state(), 1e-10, 1e-3)
