"""Parameters of the MRF actuator, loaded from TOML like every other parameter set."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from kernel.parameters import ParameterLibrary, ParameterSet, parse_parameter_table
from kernel.validation import ParameterError, check_positive, check_range

ACTUATOR_SETS = ParameterLibrary(Path(__file__).with_name("parameters"), "actuator parameter set")


@dataclass(frozen=True, kw_only=True)
class ActuatorParameters:
    """The physical chain of the knob (see ``docs/actuator-model.md`` for the equations)."""

    supply_voltage_V: float
    coil_turns: float
    coil_resistance_20C_ohm: float
    copper_temperature_coefficient_1_K: float
    coil_inductance_H: float
    eddy_time_s: float
    hysteresis_share: float
    hysteresis_threshold_A: float
    hysteresis_rate_time_s: float
    saturation_ampere_turns: float
    gap_field_saturation_T: float
    yield_stress_at_reference_Pa: float
    reference_field_T: float
    yield_stress_exponent: float
    gap_count: float
    gap_m: float
    disk_inner_radius_m: float
    disk_outer_radius_m: float
    fluid_viscosity_40C_Pa_s: float
    viscosity_temperature_coefficient_1_K: float
    seal_torque_Nmm: float
    speed_smoothing_rad_s: float
    fluid_response_time_s: float
    ambient_temperature_C: float
    coil_heat_capacity_J_K: float
    coil_to_housing_K_W: float
    housing_heat_capacity_J_K: float
    housing_to_ambient_K_W: float
    sensor_bandwidth_Hz: float
    sensor_noise_Nmm: float
    sensor_resolution_Nmm: float
    sensor_delay_s: float
    drive_speed_rad_s: float
    runout_torque_share: float
    seal_ripple_Nmm: float
    drive_speed_ripple_share: float
    driver_dead_time_s: float
    duty_resolution: float

    def __post_init__(self) -> None:
        positive = [
            ("supply voltage", self.supply_voltage_V, "V", 100.0),
            ("coil turns", self.coil_turns, "-", 1e5),
            ("coil resistance at 20 C", self.coil_resistance_20C_ohm, "ohm", 1e4),
            ("coil inductance", self.coil_inductance_H, "H", 100.0),
            ("eddy-current time constant", self.eddy_time_s, "s", 1.0),
            ("hysteresis threshold", self.hysteresis_threshold_A, "A", 10.0),
            ("saturation magnetomotive force", self.saturation_ampere_turns, "A-turns", 1e6),
            ("gap field at saturation", self.gap_field_saturation_T, "T", 3.0),
            ("yield stress at the reference field", self.yield_stress_at_reference_Pa, "Pa", 2e5),
            ("reference field", self.reference_field_T, "T", 3.0),
            ("yield-stress exponent", self.yield_stress_exponent, "-", 4.0),
            ("gap count", self.gap_count, "-", 100.0),
            ("gap", self.gap_m, "m", 0.01),
            ("disk inner radius", self.disk_inner_radius_m, "m", 0.5),
            ("fluid viscosity at 40 C", self.fluid_viscosity_40C_Pa_s, "Pa s", 100.0),
            ("speed smoothing", self.speed_smoothing_rad_s, "rad/s", 100.0),
            ("fluid response time", self.fluid_response_time_s, "s", 1.0),
            ("coil heat capacity", self.coil_heat_capacity_J_K, "J/K", 1e6),
            ("coil-to-housing resistance", self.coil_to_housing_K_W, "K/W", 1e3),
            ("housing heat capacity", self.housing_heat_capacity_J_K, "J/K", 1e7),
            ("housing-to-ambient resistance", self.housing_to_ambient_K_W, "K/W", 1e3),
            ("sensor bandwidth", self.sensor_bandwidth_Hz, "Hz", 1e5),
            ("sensor resolution", self.sensor_resolution_Nmm, "N mm", 100.0),
        ]
        for name, value, unit, high in positive:
            check_positive(name, value, unit, high)
        check_range("disk outer radius", self.disk_outer_radius_m, "m", self.disk_inner_radius_m, 0.5)
        check_range("hysteresis share", self.hysteresis_share, "-", 0.0, 1.0, low_inclusive=True,
                    high_inclusive=False)
        check_range("copper temperature coefficient", self.copper_temperature_coefficient_1_K, "1/K", 0.0, 0.01,
                    low_inclusive=True)
        check_range("viscosity temperature coefficient", self.viscosity_temperature_coefficient_1_K, "1/K",
                    -0.2, 0.0, low_inclusive=True, high_inclusive=True)
        check_range("hysteresis rate time", self.hysteresis_rate_time_s, "s", 0.0, 10.0, low_inclusive=True)
        check_range("seal torque", self.seal_torque_Nmm, "N mm", 0.0, 1e4, low_inclusive=True)
        check_range("ambient temperature", self.ambient_temperature_C, "C", -40.0, 80.0)
        check_range("sensor noise", self.sensor_noise_Nmm, "N mm", 0.0, 100.0, low_inclusive=True)
        check_range("sensor delay", self.sensor_delay_s, "s", 0.0, 0.05, low_inclusive=True)
        check_positive("drive speed", self.drive_speed_rad_s, "rad/s", 1e3)
        check_range("run-out torque share", self.runout_torque_share, "-", 0.0, 0.5, low_inclusive=True)
        check_range("seal ripple", self.seal_ripple_Nmm, "N mm", 0.0, 100.0, low_inclusive=True)
        check_range("drive speed ripple share", self.drive_speed_ripple_share, "-", 0.0, 0.5, low_inclusive=True)
        check_range("driver dead time", self.driver_dead_time_s, "s", 0.0, 1e-3, low_inclusive=True)
        check_range("duty resolution", self.duty_resolution, "-", 0.0, 0.1, low_inclusive=False)

    @property
    def full_scale_current_A(self) -> float:
        """V/R at 20 °C [A]: the current at 100 % duty."""
        return self.supply_voltage_V / self.coil_resistance_20C_ohm

    @property
    def effective_radius_m(self) -> float:
        """r_eff = (2/3)(r_o³ − r_i³)/(r_o² − r_i²) [m]."""
        ro, ri = self.disk_outer_radius_m, self.disk_inner_radius_m
        return (2.0 / 3.0) * (ro**3 - ri**3) / (ro**2 - ri**2)

    @property
    def yield_torque_per_Pa_Nmm(self) -> float:
        """Bingham yield torque of all gaps per pascal of yield stress, N·(2π/3)(r_o³ − r_i³) [N·mm/Pa]."""
        ro, ri = self.disk_outer_radius_m, self.disk_inner_radius_m
        return 1e3 * self.gap_count * (2.0 * math.pi / 3.0) * (ro**3 - ri**3)

    @property
    def viscous_torque_per_Pa_s_rad_s_Nmm(self) -> float:
        """N·π(r_o⁴ − r_i⁴)/(2h) [N·mm per (Pa·s · rad/s)]: viscous torque per viscosity and speed."""
        ro, ri = self.disk_outer_radius_m, self.disk_inner_radius_m
        return 1e3 * self.gap_count * math.pi * (ro**4 - ri**4) / (2.0 * self.gap_m)


resolve = ACTUATOR_SETS.resolve


def _read(name_or_path: str | Path) -> tuple[dict, str, tuple[str, ...] | None]:
    """The parsed file, where it came from, and its ``[mechanisms]`` list (None when the file has none)."""
    data, where = ACTUATOR_SETS.read_toml(name_or_path)
    if "mechanisms" not in data:
        return data, where, None
    table = data.pop("mechanisms")
    if not isinstance(table, dict) or set(table) != {"on"} or not isinstance(table["on"], list) \
            or not all(isinstance(name, str) for name in table["on"]):
        raise ParameterError(f"{where}: [mechanisms] must hold exactly one key, on = [names of plant mechanisms]")
    return data, where, tuple(table["on"])


def load_actuator_parameters(name_or_path: str | Path = "mrf_knob") -> ParameterSet[ActuatorParameters]:
    """The built-in knob (``mrf_knob``), the rig-calibrated twin (``mrf_knob_calibrated``) or a lab's own file.

    A file may carry a ``[mechanisms]`` table (``on = [...]``) naming the plant mechanisms it was
    calibrated with; :func:`load_actuator_mechanisms` reads it.
    """
    data, where, _ = _read(name_or_path)
    return parse_parameter_table(data, ActuatorParameters, where)


def load_actuator_mechanisms(name_or_path: str | Path = "mrf_knob") -> tuple[str, ...] | None:
    """The mechanisms a parameter file switches on (its ``[mechanisms]`` table), or None for the knob's default."""
    return _read(name_or_path)[2]
