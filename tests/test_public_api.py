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
