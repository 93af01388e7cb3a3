"""What the wheel ships: every package directory listed, the case library mapped, found or missing; what the source distribution adds."""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from bio2haptic import cases
from bio2haptic.cli import main

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _directories_with_code_or_data() -> set[str]:
    found = set()
    for top in ("kernel", "tissue_models", "bio2haptic"):
        for folder in [ROOT / top, *(ROOT / top).rglob("*")]:
            if folder.is_dir() and folder.name != "__pycache__" and any(
                    item.suffix in (".py", ".toml") for item in folder.iterdir()):
                found.add(".".join(folder.relative_to(ROOT).parts))
    return found


def test_every_package_directory_is_listed_for_the_wheel():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    assert listed - {cases.LIBRARY_PACKAGE} == _directories_with_code_or_data()
    assert cases.LIBRARY_PACKAGE in listed


def test_the_wheel_maps_the_top_level_cases_folder_onto_the_library_package():
    setuptools = PYPROJECT["tool"]["setuptools"]
    assert setuptools["package-dir"] == {cases.LIBRARY_PACKAGE: "cases"}
    assert setuptools["package-data"][cases.LIBRARY_PACKAGE] == ["*.toml"]
    assert cases.SOURCE_DIR == ROOT / "cases"
    assert len(list(cases.SOURCE_DIR.glob("*.toml"))) >= 10


def test_the_source_distribution_carries_every_path_of_the_readmes_layout():
    """The packages, the README and the licence go in by pyproject.toml; MANIFEST.in adds the rest."""
    import re

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = readme.split("## Layout", 1)[1]
    paths = {path.rstrip("/") for path in re.findall(r"^\| `([^`]+)` \|", layout, flags=re.MULTILINE)}
    by_pyproject = ({name.split(".")[0] for name in PYPROJECT["tool"]["setuptools"]["packages"]}
                    | set(PYPROJECT["tool"]["setuptools"]["package-dir"].values())
                    | {PYPROJECT["project"]["readme"], *PYPROJECT["project"]["license-files"]})
    manifest = set()
    for line in (ROOT / "MANIFEST.in").read_text(encoding="utf-8").splitlines():
        command, *arguments = line.split("#", 1)[0].split() or [""]
        if command in ("graft", "include"):
            manifest.update(arguments)
    assert len(paths) >= 10 and all((ROOT / path).exists() for path in paths | manifest)
    assert paths - by_pyproject <= manifest, sorted(paths - by_pyproject - manifest)


def test_a_checkout_reads_its_own_cases_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no ./cases here
    assert Path(str(cases.library())) == ROOT / "cases"
    assert cases.case_names() == sorted(path.stem for path in (ROOT / "cases").glob("*.toml"))
    assert cases.find_case("infusion_medium") == ROOT / "cases" / "infusion_medium.toml"


def test_cases_in_the_working_folder_come_first(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cases").mkdir()
    own = tmp_path / "cases" / "infusion_medium.toml"
    own.write_text((ROOT / "cases" / "infusion_low.toml").read_text(encoding="utf-8"), encoding="utf-8")
    (tmp_path / "cases" / "notes.txt").write_text("not a case")
    assert cases.find_case("infusion_medium") == own
    assert "notes" not in cases.case_names()
    assert cases.load_case("infusion_medium").program == cases.load_case("infusion_low").program


@pytest.mark.parametrize("library, words", [
    (lambda tmp_path: None, "case library is missing"),
    (lambda tmp_path: tmp_path / "empty", "holds no case files (*.toml)"),
])
@pytest.mark.parametrize("arguments", [["cases"], ["cases", "show", "infusion_medium"],
                                       ["render", "infusion_medium", "--out", "o"]])
def test_a_missing_or_empty_library_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, library, words,
                                                            arguments):
    (tmp_path / "empty").mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cases, "library", lambda: library(tmp_path))
    assert main(arguments) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "reinstall bio2haptic" in lines[0]
    assert lines[0].startswith(f"bio2haptic {arguments[0]}: error: ")
    assert not (tmp_path / "o").exists()


def test_listing_the_library_and_the_version_load_no_numerical_stack():
    script = ("import sys\nfrom bio2haptic.cli import main\nassert main(['cases']) == 0\n"
              "print(sorted(name for name in ('casadi', 'scipy', 'pandas', 'matplotlib') if name in sys.modules))")
    completed = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.splitlines()[-1] == "[]"
    assert len(completed.stdout.splitlines()) == len(cases.case_names()) + 1
