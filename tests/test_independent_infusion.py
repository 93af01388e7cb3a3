"""The independent infusion generator (benchmarks/independent_infusion.py): its own solver against closed forms."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erfcx

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "independent_infusion.py"
_spec = importlib.util.spec_from_file_location("independent_infusion", PATH)
generator = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = generator  # dataclasses look their module up there
_spec.loader.exec_module(generator)

BRAIN = dict(permeability_m2=1e-17, youngs_modulus_Pa=1900.0, poisson_ratio=0.35, cavity_radius_m=0.5e-3,
             outer_radius_m=30e-3, fluid_viscosity_Pa_s=0.6925e-3)
LONG_S = np.array([0.0, 1e4, 1e8, 1e10])  # far beyond the diffusion time b²/c ≈ 1e7 s


def test_generator_is_independent_of_the_models():
    imports = {line.split()[1].split(".")[0] for line in PATH.read_text().splitlines()
               if line.strip().startswith(("import ", "from "))}
    assert imports == {"__future__", "dataclasses", "numpy", "pandas", "scipy"}


def test_steady_linear_darcy_pressure_is_the_closed_form():
    """Constant permeability: p(a) = Qμ/(4πκ)·(1/a − 1/b) (the steady spherical Darcy flow)."""
    tissue = generator.Tissue(strain_coefficient_M=0.0, **BRAIN)
    flow = 1e-10
    closed = flow * tissue.fluid_viscosity_Pa_s / (4 * np.pi * tissue.permeability_m2) * (1 / 0.5e-3 - 1 / 30e-3)
    pressure = generator.solve(tissue, generator.Effects(), LONG_S, [0.0], [flow], cells=80)
    assert pressure[-1] == pytest.approx(closed, rel=2e-3)
    assert pressure[-2] == pytest.approx(pressure[-1], rel=1e-6)  # it is the steady state
    # after 3 hours still rising, below the rigid-wall solution p_ss·(1 − erfcx(√(ct)/a)) (Carslaw & Jaeger
    # 1959 §9.10; the elastic wall stores fluid and slows the rise)
    H = tissue.aggregate_modulus_Pa
    c = tissue.permeability_m2 * H / tissue.fluid_viscosity_Pa_s
    rigid = flow * tissue.fluid_viscosity_Pa_s / (4 * np.pi * tissue.permeability_m2 * 0.5e-3) * (
        1 - erfcx(np.sqrt(c * LONG_S[1]) / 0.5e-3))
    assert 0.5 * rigid < pressure[1] < rigid


def test_steady_pressure_with_exponential_permeability_is_the_kirchhoff_closed_form():
    """κ = κ0·exp(M·p/H): p(a) = (H/M)·ln(1 + M·p_lin/H) (REFERENCES: Kirchhoff transform)."""
    tissue = generator.Tissue(strain_coefficient_M=10.0, **BRAIN)
    pressure = generator.solve(tissue, generator.Effects(), LONG_S, [0.0], [1e-10], cells=80)
    assert pressure[-1] == pytest.approx(tissue.steady_tip_pressure_Pa(1e-10), rel=1e-4)
    assert pressure[-1] == pytest.approx(2493.2, rel=1e-3)  # docs/infusion-model.md: 2.49 kPa at 1e-10 m^3/s


def test_a_leak_lowers_the_plateau_and_a_drift_only_adds_its_warm_up():
    tissue = generator.Tissue(strain_coefficient_M=10.0, **BRAIN)
    t = np.arange(0.0, 601.0, 50.0)
    clean = generator.solve(tissue, generator.Effects(), t, [0.0], [1e-10])
    leaking = generator.solve(tissue, generator.Effects(leak_coefficient=1e-13, leak_opening_Pa=1000.0), t,
                              [0.0], [1e-10])
    drifting = generator.solve(tissue, generator.Effects(drift_Pa=100.0, drift_time_s=200.0), t, [0.0], [1e-10])
    assert leaking[-1] < clean[-1] - 50.0
    np.testing.assert_allclose(drifting - clean, 100.0 * (1 - np.exp(-t / 200.0)), atol=1e-6)


def test_the_case_list_is_fixed_and_measures_its_snr():
    cases = generator.case_set()
    assert [c.answer for c in cases].count("none") == 8 and len(cases) == 27
    assert [c.answer for c in cases[-3:]] == ["+".join(pair) for pair in generator.PAIRS]
    assert [c.seed for c in generator.case_set()] == [c.seed for c in cases]
    recording, held, snr, window = generator.recordings(cases[8])  # the first backflow case
    assert list(recording.columns) == ["t_s", "Q_m3_s", "p_Pa"] and len(recording) == len(held) == 601
    assert snr > 0 and window[0] < window[1]
    assert np.all(np.diff(recording.p_Pa.to_numpy() % 1.0) == 0.0)  # quantised to 1 Pa


def test_the_library_bulk_creep_is_the_generators_standard_linear_solid():
    """Two discretisations of one physics: the whole solid creeping, the permeability on the total strain."""
    from tissue_models.infusion import DEFAULT_MECHANISMS, InfusionModel, InfusionParameters
    from tissue_models.schedules import FlowSchedule

    tissue = generator.Tissue(strain_coefficient_M=10.0, **BRAIN)
    effects = generator.Effects(creep_fraction=1.0, creep_time_s=100.0)
    t = np.arange(0.0, 1201.0, 10.0)
    reference = generator.solve(tissue, effects, t, [0.0, 600.0], [1e-10, 0.0], cells=80)
    clean = generator.solve(tissue, generator.Effects(), t, [0.0, 600.0], [1e-10, 0.0], cells=80)
    parameters = InfusionParameters(**BRAIN, strain_coefficient_M=10.0, holmes_mow_alpha=0.0, solid_fraction_0=0.0,
                                    line_compliance_m3_Pa=0.0, line_resistance_Pa_s_m3=1.0, backflow_opening_Pa=0.0,
                                    backflow_conductance_m3_Pa_s=0.0, viscoelastic_fraction=1.0,
                                    viscoelastic_time_s=100.0, sensor_offset_Pa=0.0, sensor_drift_Pa_s=0.0,
                                    sensor_drift_time_s=1e9)
    schedule = FlowSchedule.from_series(t, np.where(t < 600.0, 1e-10, 0.0))
    model = InfusionModel(parameters, mechanisms=DEFAULT_MECHANISMS | {"bulk_viscoelasticity"}, n_cells=80)
    library = model.solve(schedule, t).measured_pressure_Pa
    effect = np.sqrt(np.mean((reference - clean) ** 2))
    assert effect > 100.0  # Pa: the creep is large here
    assert np.sqrt(np.mean((library - reference) ** 2)) < 0.03 * effect


def test_the_noise_free_recordings_are_the_noisy_ones_without_their_noise_and_quantisation():
    case = generator.case_set()[8]
    noisy, _, snr, window = generator.recordings(case)
    clean, _, clean_snr, clean_window = generator.recordings(case, noiseless=True)
    assert (clean_snr, clean_window) == (snr, window)
    noise = noisy.p_Pa.to_numpy() - clean.p_Pa.to_numpy()
    assert np.std(noise) > 10 * generator.QUANTUM_PA  # the noise, not just its quantisation
    assert np.any(clean.p_Pa.to_numpy() % generator.QUANTUM_PA != 0.0)  # not quantised
    null = dataclasses.replace(case, label=(), effects=generator.Effects())
    noisy_null, clean_null = generator.recordings(null)[0], generator.recordings(null, noiseless=True)[0]
    # the same noise on both: the effect is kept whole, to within the quantisation
    effect = (noisy.p_Pa - noisy_null.p_Pa).to_numpy()
    assert np.abs((clean.p_Pa - clean_null.p_Pa).to_numpy() - effect).max() <= generator.QUANTUM_PA
    assert np.abs(effect).max() > 100 * generator.QUANTUM_PA
