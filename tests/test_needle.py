"""Needle-insertion phase model: limits, continuity, trends, phases, engines."""

import dataclasses

import numpy as np
import pytest

from tissue_models.needle import PHASES, NeedleModel, NeedleMotion, load_needle_parameters
from kernel.validation import ParameterError


@pytest.fixture(scope="module")
def brain():
    return load_needle_parameters("needle_brain").values


@pytest.fixture(scope="module")
def standard(brain):
    return NeedleModel(brain).simulate(NeedleMotion.standard())


def test_every_phase_appears_in_order_on_the_standard_profile(standard):
    changes = [standard.phase[0]] + [b for a, b in zip(standard.phase[:-1], standard.phase[1:]) if a != b]
    assert changes == list(PHASES)
    kinds = [event.kind for event in standard.events]
    assert kinds == ["contact", "puncture", "hold_start", "hold_end", "retraction_start", "exit"]
    puncture = standard.events_of("puncture")[0]
    assert puncture.layer == "pia_arachnoid" and 0.01 < puncture.force_N < 0.5


def test_quasi_static_contact_tends_to_the_polynomial(brain):
    layer = brain.layers[0]

    def deviation(speed, mechanisms=None):
        motion = NeedleMotion.standard(depth_m=2e-3, speed_m_s=speed, hold_s=0.0, dt_s=min(1e-3, 2e-6 / speed))
        model = NeedleModel(brain) if mechanisms is None else NeedleModel(brain, mechanisms=mechanisms)
        result = model.simulate(motion)
        contact = (result.phase == "contact") & (result.z_m > 0.5e-3)
        delta = result.z_m[contact]
        polynomial = layer.stiffness_a1_N_m * delta + layer.stiffness_a2_N_m2 * delta**2
        assert contact.sum() > 100
        return np.max(np.abs(result.contact_N[contact] / polynomial - 1.0))

    deviations = [deviation(speed) for speed in (1e-3, 1e-4, 2e-5)]
    assert deviations[0] > 0.05  # the viscous branch matters at 1 mm/s
    assert deviations[1] < 0.2 * deviations[0] and deviations[2] < 0.3 * deviations[1]  # vanishes as v -> 0
    assert deviation(1e-3, mechanisms={"rate_dependent_rupture"}) < 1e-12  # exact without the branch


def test_force_is_continuous_except_at_punctures(brain):
    jumps = []
    for dt in (1e-3, 1e-4):
        result = NeedleModel(brain).simulate(NeedleMotion.standard(dt_s=dt))
        change = np.abs(np.diff(result.force_N))
        rupture = np.array([np.argmin(np.abs(result.t_s - event.t_s)) for event in result.events_of("puncture")])
        assert change[rupture - 1].min() > 0.02  # the puncture drop is a real jump
        change[rupture - 1] = 0.0
        jumps.append(change.max())
    assert jumps[0] < 2e-3  # largest step between 1 kHz samples, elsewhere
    assert jumps[1] < 0.2 * jumps[0]  # and it shrinks with the sample interval: no hidden jump


def test_rupture_force_and_deflection_fall_as_speed_rises(brain):
    model = NeedleModel(brain)
    forces, deflections = [], []
    for speed in (0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3):
        result = model.simulate(NeedleMotion.standard(depth_m=6e-3, speed_m_s=speed, hold_s=0.0,
                                                      acceleration_m_s2=1.0))
        puncture = result.events_of("puncture")[0]
        forces.append(puncture.force_N)
        deflections.append(puncture.z_m)
    assert np.all(np.diff(forces) < 0), forces
    assert np.all(np.diff(deflections) < 0), deflections


def test_hold_relaxation_is_monotone_and_bounded(brain, standard):
    hold = standard.phase == "hold"
    force = standard.force_N[hold]
    start = standard.force_N[np.argmax(hold) - 1]
    assert np.all(np.diff(force) <= 1e-15)
    long_term = 1.0 - brain.relaxation_g1 - brain.relaxation_g2
    assert np.all(force >= long_term * start - 1e-12) and np.all(force <= start + 1e-12)
    assert force[-1] < 0.6 * start  # it does relax
    without = NeedleModel(brain, mechanisms={"contact_viscoelasticity", "rate_dependent_rupture",
                                             "velocity_dependent_friction"}).simulate(NeedleMotion.standard())
    np.testing.assert_allclose(np.ptp(without.force_N[without.phase == "hold"]), 0.0, atol=1e-12)


def test_retraction_friction_opposes_motion(standard):
    retracting = (standard.phase == "retraction") & (standard.velocity_m_s < -1e-4) & (standard.z_m > 0.5e-3)
    settled = retracting & (np.abs(standard.tip_N) < 1e-3 * np.abs(standard.friction_N))
    assert settled.sum() > 5000
    assert np.all(standard.friction_N[settled] < 0.0)
    np.testing.assert_allclose(standard.force_N[settled], standard.friction_N[settled], rtol=2e-3)  # friction only
    outside = standard.z_m < -0.2e-3
    np.testing.assert_allclose(standard.force_N[outside & (standard.t_s > 25)], 0.0, atol=1e-6)


def test_friction_grows_with_inserted_length_and_speed(brain):
    slow = NeedleModel(brain).simulate(NeedleMotion.standard(speed_m_s=1e-3, hold_s=0.0))
    fast = NeedleModel(brain).simulate(NeedleMotion.standard(speed_m_s=5e-3, hold_s=0.0))
    for result, speed in ((slow, 1e-3), (fast, 5e-3)):
        cruising = np.abs(result.velocity_m_s - speed) < 1e-9
        inserting = (result.phase == "insertion") & (result.z_m > 5e-3) & cruising
        assert inserting.sum() > 500
        assert np.all(np.diff(result.friction_N[inserting]) > 0)
    depth = 15e-3
    assert fast.friction_N[np.argmax(fast.z_m > depth)] > 1.2 * slow.friction_N[np.argmax(slow.z_m > depth)]


def test_casadi_and_python_engines_agree(brain):
    motion = NeedleMotion.standard(depth_m=8e-3, hold_s=2.0)
    fast = NeedleModel(brain).simulate(motion)
    plain = NeedleModel(brain).simulate(motion, engine="python")
    np.testing.assert_allclose(fast.force_N, plain.force_N, rtol=0, atol=1e-12)
    assert (fast.phase == plain.phase).all()


def test_online_step_matches_the_batch_run(brain):
    model = NeedleModel(brain)
    motion = NeedleMotion.standard(depth_m=5e-3, hold_s=0.5, dt_s=2e-3)
    batch = model.simulate(motion)
    state = model.initial_state(motion.z_m[0])
    forces, phases = [], []
    for z in motion.z_m:
        state, out = model.step(state, z, 2e-3)
        forces.append(out["force_N"])
        phases.append(out["phase"])
    np.testing.assert_allclose(forces, batch.force_N, rtol=0, atol=1e-12)
    assert phases == list(batch.phase)


def test_an_extra_membrane_adds_a_second_puncture(brain):
    membrane = dataclasses.replace(brain.layers[0], name="ventricle_wall", top_m=10e-3)
    white = brain.layers[2]
    deeper = dataclasses.replace(white, name="deep_white_matter", top_m=10.2e-3)
    tissue = dataclasses.replace(brain, layers=(*brain.layers, membrane, deeper))
    result = NeedleModel(tissue).simulate(NeedleMotion.standard())
    punctures = result.events_of("puncture")
    assert [event.layer for event in punctures] == ["pia_arachnoid", "ventricle_wall"]
    assert punctures[1].z_m > 10e-3


def test_without_the_membrane_the_tip_cuts_straight_in(brain):
    result = NeedleModel(brain.without_layers(["pia_arachnoid"])).simulate(NeedleMotion.standard())
    assert "contact" not in set(result.phase) and not result.events_of("puncture")
    assert "insertion" in set(result.phase)


def test_soft_tissue_reference_is_an_order_stronger_than_brain(standard):
    liver = load_needle_parameters("needle_soft_tissue").values
    result = NeedleModel(liver).simulate(NeedleMotion.standard(depth_m=40e-3, speed_m_s=3e-3))
    assert result.force_N.max() > 10 * standard.force_N.max()
    assert 0.3 < result.events_of("puncture")[0].force_N < 3.0


@pytest.mark.parametrize(
    "keyword, value, words",
    [
        ("speed_m_s", -1e-3, "insertion speed"),
        ("speed_m_s", 0.0, "insertion speed"),
        ("speed_m_s", float("nan"), "finite"),
        ("depth_m", 2.0, "insertion depth [m]"),  # 2 m: a depth typed in mm/cm
        ("hold_s", float("inf"), "hold duration"),
    ],
)
def test_bad_motion_is_named(keyword, value, words):
    with pytest.raises(ParameterError, match=words.replace("[", r"\[").replace("]", r"\]")):
        NeedleMotion.standard(**{keyword: value})


def test_bad_series_and_layers_are_named(brain):
    with pytest.raises(ParameterError, match="strictly increasing"):
        NeedleMotion(np.array([0.0, 1.0, 0.5]), np.zeros(3))
    with pytest.raises(ParameterError, match="needle speed"):
        NeedleMotion(np.array([0.0, 1e-3]), np.array([0.0, 0.01]))  # 10 m/s
    with pytest.raises(ParameterError, match="layer top depths"):
        dataclasses.replace(brain, layers=(brain.layers[0], brain.layers[2], brain.layers[1]))
    with pytest.raises(ParameterError, match="layer 'pia_arachnoid': rupture force"):
        dataclasses.replace(brain.layers[0], rupture_force_N=-0.1)
    with pytest.raises(ParameterError, match="g1 \\+ g2"):
        dataclasses.replace(brain, relaxation_g1=0.7, relaxation_g2=0.4)
    with pytest.raises(ParameterError, match="unknown needle mechanism"):
        NeedleModel(brain, mechanisms={"backlash"})
    with pytest.raises(ParameterError, match="unknown layer"):
        brain.without_layers(["dura"])


@pytest.mark.parametrize("name", ["needle_brain", "needle_soft_tissue", "needle_liver"])
def test_needle_sets_name_a_source_for_every_value(name):
    loaded = load_needle_parameters(name)
    layer_fields = {f.name for f in dataclasses.fields(loaded.values.layers[0])} - {"name"}
    expected = {f.name for f in dataclasses.fields(loaded.values)} - {"layers"}
    expected |= {f"layers.{layer.name}.{key}" for layer in loaded.values.layers for key in layer_fields}
    assert set(loaded.sources) == expected
    assert all(len(text) > 10 for text in loaded.sources.values())


def test_contact_events_name_the_pressed_membrane_even_across_a_pause(brain):
    t = np.arange(0.0, 6.0, 1e-3)
    z = np.clip(np.where(t < 2.0, 1e-3 * (t - 0.5), np.where(t < 3.0, 1.5e-3, 1.5e-3 + 1e-3 * (t - 3.0))),
                -0.5e-3, None)
    result = NeedleModel(brain).simulate(NeedleMotion(t, z))
    contacts = result.events_of("contact")
    assert [event.layer for event in contacts] == ["pia_arachnoid"]
    assert "hold" in set(result.phase[(result.t_s > 2.1) & (result.t_s < 2.9)])


def test_no_friction_while_a_deep_membrane_is_only_dimpled(brain):
    membrane = dataclasses.replace(brain.layers[0], name="ventricle_wall", top_m=10e-3)
    deeper = dataclasses.replace(brain.layers[2], name="deep_white_matter", top_m=10.2e-3)
    tissue = dataclasses.replace(brain, layers=(*brain.layers, membrane, deeper))
    result = NeedleModel(tissue).simulate(NeedleMotion.standard())
    dimpling = (result.phase == "contact") & (result.z_m > 10.5e-3)
    assert dimpling.sum() > 100
    assert np.ptp(result.friction_N[dimpling]) < 0.02 * result.friction_N[dimpling].max()


def test_online_step_rejects_impossible_speed(brain):
    model = NeedleModel(brain)
    with pytest.raises(ParameterError, match="needle speed"):
        model.step(model.initial_state(0.0), 0.2, 1e-3)  # 200 m/s


def test_needle_files_reject_unknown_layer_keys(tmp_path):
    from tissue_models.parameter_sets import TISSUE_SETS
    text = (TISSUE_SETS.folder / "needle_brain.toml").read_text()
    broken = tmp_path / "broken.toml"
    broken.write_text(text.replace("[layers.grey_matter]\n", "[layers.grey_matter]\ncutting_force_mN = 15.0\n"))
    with pytest.raises(ParameterError, match=r"\[layers.grey_matter\]: unknown keys \['cutting_force_mN'\]"):
        load_needle_parameters(broken)
    quoted = tmp_path / "quoted.toml"
    quoted.write_text(text.replace("cutting_force_N = 0.015", 'cutting_force_N = "0.015"'))
    with pytest.raises(ParameterError, match="cutting_force_N must be a number"):
        load_needle_parameters(quoted)


def test_extra_membrane_mechanism_adds_a_puncture_where_its_parameters_say(brain):
    tissue = dataclasses.replace(brain, extra_membrane_depth_m=12e-3, extra_membrane_rupture_force_N=0.03)
    nominal = NeedleModel(tissue).simulate(NeedleMotion.standard())
    extra = NeedleModel(tissue, mechanisms=NeedleModel(tissue).mechanisms | {"extra_membrane"}).simulate(
        NeedleMotion.standard())
    assert [event.layer for event in nominal.events_of("puncture")] == ["pia_arachnoid"]
    punctures = extra.events_of("puncture")
    assert [event.layer for event in punctures] == ["pia_arachnoid", "extra_membrane"]
    assert 12e-3 < punctures[1].z_m < 16e-3
    touched = next(event.t_s for event in extra.events_of("contact") if event.layer == "extra_membrane")
    before = nominal.force_N[nominal.t_s < touched]
    assert before.size > 5000
    np.testing.assert_allclose(extra.force_N[: before.size], before, atol=1e-12)  # nothing changes above it


def test_sensor_drift_mechanism_reads_offset_plus_drift(brain):
    drifting = dataclasses.replace(brain, sensor_offset_N=0.004, sensor_drift_N_s=-1e-4)
    model = NeedleModel(drifting, mechanisms=NeedleModel(drifting).mechanisms | {"sensor_drift"})
    result = model.simulate(NeedleMotion.standard(depth_m=5e-3, hold_s=1.0))
    np.testing.assert_allclose(result.measured_force_N, result.force_N + 0.004 - 1e-4 * result.t_s)
    plain = NeedleModel(brain).simulate(NeedleMotion.standard(depth_m=5e-3, hold_s=1.0))
    np.testing.assert_array_equal(plain.measured_force_N, plain.force_N)


def test_sensor_drift_settles_after_its_time(brain):
    """s·τ·(1 − e^(−t/τ)): the rate s at first, the level s·τ once t ≫ τ (the infusion's drift family)."""
    settling = dataclasses.replace(brain, sensor_drift_N_s=2e-3, sensor_drift_time_s=1.0)
    model = NeedleModel(settling, mechanisms=NeedleModel(settling).mechanisms | {"sensor_drift"})
    result = model.simulate(NeedleMotion.standard(depth_m=5e-3, hold_s=4.0))
    drift = result.measured_force_N - result.force_N
    early, late = result.t_s < 0.02, result.t_s > 10 * 1.0
    assert late.sum() > 100
    np.testing.assert_allclose(drift[early], 2e-3 * result.t_s[early], rtol=0.02, atol=1e-12)
    np.testing.assert_allclose(drift[late], 2e-3 * 1.0, rtol=1e-4)


def test_liver_set_gives_the_magnitudes_it_was_measured_with():
    """needle_liver quotes medians of 38 de Jong & Dankelman insertions (benchmarks/de_jong_liver.py)."""
    liver = load_needle_parameters("needle_liver").values
    motion = NeedleMotion.standard(depth_m=85e-3, speed_m_s=5e-3, hold_s=55.0, start_m=0.0, dt_s=2e-3)
    result = NeedleModel(liver).simulate(motion)
    contact, puncture = result.events_of("contact")[0], result.events_of("puncture")[0]
    assert puncture.force_N == pytest.approx(0.24, rel=0.1)  # measured: 0.24 N after 1.09 mm
    assert 0.8e-3 < puncture.z_m - contact.z_m < 1.5e-3
    inserting = (result.phase == "insertion") & (result.z_m > 10e-3) & (result.z_m < 80e-3)
    slope, intercept = np.polyfit(result.z_m[inserting], result.force_N[inserting], 1)
    assert slope == pytest.approx(15.4, rel=0.05) and intercept == pytest.approx(0.26, abs=0.05)
    held = result.phase == "hold"
    assert result.force_N[held][-1] / result.force_N[held][0] == pytest.approx(0.436, abs=0.04)  # after 55 s
