"""Optional dependencies are extras: the quick start needs none of them, a command that does says so in one line."""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
EXTRAS = ("dask", "distributed", "mpmath", "bokeh", "mkdocs")
# a python that cannot import the extras' packages, as after a plain 'pip install .'
WITHOUT_EXTRAS = f"""
import importlib.abc, sys
class Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {EXTRAS!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Absent())
"""


def _names(requirements) -> set[str]:
    return {requirement.split("[")[0].split(">")[0].split("<")[0].split("=")[0].strip().lower()
            for requirement in requirements}


def test_the_extras_group_the_optional_dependencies_and_the_test_extra_has_them_all():
    core = _names(PYPROJECT["dependencies"])
    extras = PYPROJECT["optional-dependencies"]
    assert {"dask", "mpmath", "bokeh", "mkdocs"}.isdisjoint(core)
    assert "dask" in _names(extras["batch"]) and "mkdocs" in _names(extras["docs"])
    test = extras["test"]
    assert any(requirement.startswith("bio2haptic[") and all(name in requirement for name in extras if name != "test")
               for requirement in test)
    assert "mpmath" in _names(test)


def test_casadi_has_an_upper_bound():
    (casadi,) = [requirement for requirement in PYPROJECT["dependencies"] if requirement.startswith("casadi")]
    assert "<4" in casadi.replace(" ", "")


def _run_without_extras(code: str, tmp_path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS + code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_the_quick_start_path_imports_no_extra(tmp_path):
    done = _run_without_extras("import bio2haptic.cli, bio2haptic.pipeline, bio2haptic.knob, bio2haptic.identify, "
                               "bio2haptic.diagnose.report, tissue_models.analytic\nprint('imported')", tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "imported", done.stderr[-2000:]


def test_a_batch_command_without_dask_is_one_line_and_exit_2(tmp_path):
    done = _run_without_extras("from bio2haptic.cli import main\n"
                               "sys.exit(main(['diagnose-batch', '.', '--kind', 'damper']))", tmp_path)
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr == ("bio2haptic diagnose-batch: error: diagnose-batch runs on Dask, which is not installed: "
                           "pip install 'bio2haptic[batch]'\n")
