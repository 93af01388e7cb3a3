"""A newcomer's install: build the wheel, install it in a fresh environment, use it from another folder.

The wheel is built from a copy of the sources (the checkout stays clean) and installed
without its dependencies into a new virtual environment; the dependencies come from the
interpreter running the tests (a ``.pth`` file, written after the install, lists its
site-packages after the new environment's own, so a copy of bio2haptic installed there
is never the one tested), so nothing is downloaded but the build backend. Every command then
runs from an empty temporary folder, so only what the wheel carries can be found.
"""

import hashlib
import json
import os
import re
import shutil
import signal
import site
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "kernel", "tissue_models", "bio2haptic", "cases")
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["version"]
LIBRARY = sorted(path.stem for path in (ROOT / "cases").glob("*.toml"))


def _run(command, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([str(part) for part in command], capture_output=True, text=True, **kwargs)


def _pip_version() -> tuple[int, ...]:
    completed = _run([sys.executable, "-m", "pip", "--version"])
    found = re.match(r"pip (\d+)\.(\d+)", completed.stdout)
    if completed.returncode != 0 or found is None:
        pytest.skip(f"pip does not run under {sys.executable}, so no wheel can be built or installed: "
                    f"{(completed.stderr or completed.stdout).strip()[-300:]}")
    return tuple(int(part) for part in found.groups())


def _copy_sources(target: Path) -> Path:
    target.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in SOURCES:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, target / name, ignore=ignore)
        else:
            shutil.copy2(source, target / name)
    return target


def _dependency_paths() -> list[str]:
    paths = list(site.getsitepackages())
    if site.ENABLE_USER_SITE and Path(site.getusersitepackages()).is_dir():
        paths.append(site.getusersitepackages())
    return paths


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    """A fresh virtual environment with the wheel installed; its python, bin folder and site-packages."""
    pip_version = _pip_version()
    work = tmp_path_factory.mktemp("install")
    source = _copy_sources(work / "source")
    built = _run([sys.executable, "-m", "pip", "wheel", source, "--no-deps", "-w", work / "dist", "-q"])
    assert built.returncode == 0, f"the wheel did not build:\n{built.stderr[-3000:]}"
    wheels = list((work / "dist").glob("bio2haptic-*.whl"))
    assert len(wheels) == 1, wheels

    environment = work / "venv"
    with_pip = pip_version < (22, 3)  # older pip cannot install into another interpreter (--python)
    made = _run([sys.executable, "-m", "venv", *([] if with_pip else ["--without-pip"]), environment])
    if made.returncode != 0:
        pytest.skip(f"venv cannot make an environment here: {made.stderr.strip()[-300:]}")
    bin_dir = environment / ("Scripts" if os.name == "nt" else "bin")
    python = bin_dir / ("python.exe" if os.name == "nt" else "python")
    installer = [python, "-m", "pip"] if with_pip else [sys.executable, "-m", "pip", "--python", python]
    done = _run([*installer, "install", "--no-deps", "--no-index", "-q", wheels[0]])
    assert done.returncode == 0, f"the wheel did not install:\n{done.stderr[-3000:]}"
    # only now the dependencies: a bio2haptic installed beside them would have looked installed already
    purelib = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    assert (purelib / "bio2haptic" / "case_library").is_dir(), f"the wheel did not install into {purelib}"
    (purelib / "_test_dependencies.pth").write_text("\n".join(_dependency_paths()) + "\n", encoding="utf-8")
    elsewhere = work / "elsewhere"
    elsewhere.mkdir()
    return {"python": python, "bin": bin_dir, "purelib": purelib.resolve(), "cwd": elsewhere}


def _bio2haptic(installed: dict, *arguments) -> subprocess.CompletedProcess:
    environment = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME")}
    environment["MPLBACKEND"] = "Agg"
    script = installed["bin"] / ("bio2haptic.exe" if os.name == "nt" else "bio2haptic")
    return _run([script, *arguments], cwd=installed["cwd"], env=environment)


def test_the_installed_command_reports_its_version(installed):
    completed = _bio2haptic(installed, "--version")
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == f"bio2haptic {VERSION}"


def test_the_installed_library_lists_every_case_of_the_repository(installed):
    completed = _bio2haptic(installed, "cases")
    assert completed.returncode == 0, completed.stderr
    listed = [line.split()[0] for line in completed.stdout.splitlines()]
    assert listed == LIBRARY and len(listed) >= 10
    assert "infusion_medium              infusion" in completed.stdout


def test_an_installed_case_is_read_from_the_package_data(installed):
    completed = _bio2haptic(installed, "cases", "show", "infusion_medium")
    assert completed.returncode == 0, completed.stderr
    title = tomllib.loads((ROOT / "cases" / "infusion_medium.toml").read_text(encoding="utf-8"))["case"]["title"]
    assert completed.stdout.startswith(f"infusion_medium: {title}")
    shown = Path(completed.stdout.split("file            ")[1].strip()).resolve()
    assert shown == installed["purelib"] / "bio2haptic" / "case_library" / "infusion_medium.toml"


def test_an_installed_render_writes_its_outputs_and_a_traceable_report(installed):
    out = installed["cwd"] / "render_medium"
    completed = _bio2haptic(installed, "render", "infusion_medium", "--out", out)
    assert completed.returncode == 0, completed.stderr
    assert sorted(path.name for path in out.iterdir()) == ["closed_loop.csv", "figure.png", "reference.csv",
                                                           "report.json"]
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    reference = pd.read_csv(out / "reference.csv")
    assert reference.T_ref_Nmm.between(20.0, 300.0).all() and set(reference.phase) == {"infusion", "relaxation"}

    report = json.loads((out / "report.json").read_text())
    assert report["case"]["name"] == "infusion_medium" and report["verdict"] in ("pass", "warn")
    assert Path(report["case"]["file"]).resolve().is_relative_to(installed["purelib"])
    record = report["provenance"]
    assert record["version"] == VERSION
    assert record["git"] == {"commit": None, "dirty": None}  # an installed copy is no checkout
    case_bytes = (ROOT / "cases" / "infusion_medium.toml").read_bytes()
    assert record["inputs"]["case"]["sha256"] == hashlib.sha256(case_bytes).hexdigest()
    assert record["parameters"]["infusion"]["permeability_m2"] == pytest.approx(1e-17, rel=1e-12)
    assert f"verdict         {report['verdict']}" in completed.stdout


def _readme_commands() -> list[str]:
    """The lines of the README's "Using it" block, without their comments."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Using it", 1)[1].split("```", 2)[1]
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()]


def test_every_readme_command_runs_as_written_from_an_empty_folder(installed):
    """The "Using it" block, line by line, with the installed command, in an empty folder.

    ``rig-sim`` runs in the background (as in another terminal) until the lines after it are
    done; the ``console`` server is started, must say where it serves, and is stopped with
    Ctrl-C; ``COMMAND --help`` is tried with every command.
    """
    from bio2haptic.cli import COMMANDS

    folder = installed["cwd"] / "readme"
    folder.mkdir()
    environment = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME")}
    environment.update(MPLBACKEND="Agg", PATH=f"{installed['bin']}{os.pathsep}{environment.get('PATH', '')}")
    commands = _readme_commands()
    assert len(commands) >= 25 and all(line.split()[0] in ("bio2haptic", "head") for line in commands)
    expanded = []
    for line in commands:
        expanded += [line.replace("COMMAND", name) for name in COMMANDS] if "COMMAND" in line else [line]
    rig, failures = None, []
    try:
        for line in expanded:
            if line.startswith("bio2haptic rig-sim") and "--help" not in line:
                rig = subprocess.Popen(["bash", "-c", f"exec {line}"], cwd=folder, env=environment, text=True,
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
                assert "listening" in rig.stdout.readline(), "rig-sim did not start"
                continue
            if line.startswith("bio2haptic console") and "--help" not in line:
                failures += _serve_and_stop(line, folder, environment)
                continue
            for attempt in range(3):
                done = subprocess.run(["bash", "-c", line], cwd=folder, env=environment, capture_output=True,
                                      text=True, timeout=600)
                # a stream a loaded test machine starves (the rig's watchdog ends it) is tried again, as a
                # user would; its recording is removed first, since stream refuses to overwrite it
                if done.returncode != 1 or "stopped sending telemetry" not in done.stderr or attempt == 2:
                    break
                (folder / line.split("--record ")[1].split()[0]).unlink()
            if done.returncode != 0:
                failures.append(f"{line}\n  exit {done.returncode}: {(done.stderr or done.stdout).strip()[-600:]}")
    finally:
        if rig is not None:
            rig.send_signal(signal.SIGINT)
            rig.wait(timeout=30)
            rig.stdout.close()
    assert not failures, "\n".join(failures)
    assert rig is not None and rig.returncode in (0, 130)
    # the example infusion recording shows what example-data says it carries: the diagnosis names
    # the creep, and its estimates lie within three standard errors of the values the recording
    # was made with. (One recording cannot test a 95 % interval: its noise put the fraction 1.7
    # errors low, and a solver change at its tolerance moved that to 2.3, outside the interval;
    # the intervals' coverage is tested over 200 draws in test_uncertainty.py.)
    from bio2haptic.example_data import INFUSION_CREEP

    diagnosis = json.loads((folder / "report.json").read_text())
    assert diagnosis["verdict"] == "tissue_viscoelasticity"
    improved = diagnosis["standard_errors"]["improved"]["params"]
    for name, value in INFUSION_CREEP.items():
        entry = improved[name]
        errors = abs(np.log(value / entry["value"])) / entry["standard_error_ln"]  # both are log-scaled
        assert errors <= 3.0, (name, value, entry)


def _serve_and_stop(line: str, folder: Path, environment: dict) -> list[str]:
    """Start a server command, wait for the line saying where it serves, stop it with Ctrl-C."""
    server = subprocess.Popen(["bash", "-c", f"exec {line}"], cwd=folder, env=environment, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        first = server.stdout.readline()
        time.sleep(2.0)  # serving: its event loop answers Ctrl-C from now on
        server.send_signal(signal.SIGINT)
        server.wait(timeout=60)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
        server.stdout.close()
    if "http://" not in first or server.returncode not in (0, 130, -signal.SIGINT):
        return [f"{line}\n  exit {server.returncode}: {first.strip()[-600:]}"]
    return []

