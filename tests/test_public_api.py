"""The packages' public names: each one resolves, and importing a package loads nothing heavy."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bio2haptic", "tissue_models", "bio2haptic.diagnose", "bio2haptic.actuator", "bio2haptic.rig")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_resolves(package):
    module = importlib.import_module(package)
    assert module.__all__, package
    for name in module.__all__:
        assert getattr(module, name) is not None, (package, name)
    assert set(module.__all__) <= set(dir(module))


def test_an_unknown_name_is_an_attribute_error():
    import bio2haptic

    with pytest.raises(AttributeError, match="has no attribute 'renderr'"):
        bio2haptic.renderr  # noqa: B018


def test_importing_the_packages_loads_no_numerical_stack():
    script = ("import sys, bio2haptic, tissue_models, bio2haptic.diagnose, bio2haptic.actuator\n"
              "print(sorted(name for name in ('casadi', 'scipy', 'pandas', 'matplotlib') if name in sys.modules))")
    completed = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == "[]"


def test_the_readme_example_renders(tmp_path):
    from bio2haptic import load_case, load_knob, render, write

    rendering = write(render(load_case("needle_fast"), load_knob("mrf_knob")), tmp_path / "out")
    assert [path.name for path in rendering.files] == ["reference.csv", "closed_loop.csv", "report.json", "figure.png"]
    assert all(path.stat().st_size > 0 for path in rendering.files)


def test_results_are_tables(tmp_path):
    """Renderings, model results and diagnoses give DataFrames; a rendering plots and writes itself."""
    import numpy as np
    import pandas as pd

    from bio2haptic import load_case, load_knob, render, run_diagnosis
    from tissue_models import FlowSchedule, InfusionModel, InfusionParameters, load_parameter_set

    rendering = render(load_case("needle_fast"), load_knob())
    table = rendering.to_pandas()
    assert {"t_s", "model_t_s", "F_N", "T_ref_Nmm", "phase", "T_Nmm", "alpha"} <= set(table.columns)
    assert len(table) == len(rendering.closed_loop)
    assert rendering.plot(tmp_path / "figure.svg").stat().st_size > 0
    with pytest.raises(ValueError, match="unknown format"):
        rendering.plot(tmp_path / "figure.txt")

    tissue = load_parameter_set("brain_white_matter", InfusionParameters).values
    solved = InfusionModel(tissue).solve(FlowSchedule.constant(1e-10, infuse_s=600, relax_s=600))
    assert list(solved.to_pandas().columns[:3]) == ["t_s", "flow_m3_s", "tip_pressure_Pa"]

    t = np.linspace(0.0, 2.0, 2001)
    x = 0.01 * np.sin(2.0 * np.pi * t)
    from bio2haptic.actuator import damper
    force = damper.damper_force(damper.load_damper_parameters().values, (), t, np.ones_like(t), x,
                                np.gradient(x, t))
    recording = pd.DataFrame({"t_s": t, "u_V": 1.0, "x_m": x,
                              "F_N": force + np.random.default_rng(1).normal(0.0, 1.0, t.size)})
    d = run_diagnosis(recording, kind="damper")
    assert d.verdict == "none"
    assert list(d.to_pandas().columns) == ["t_s", "phase", "measured", "nominal"]
