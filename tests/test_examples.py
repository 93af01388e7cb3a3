"""The worked examples of docs/examples/ run as written, each in an empty folder.

A page's blocks run in order: a fenced block after ``<!-- write: NAME -->`` is written to
NAME; the ``$ `` lines of a ``console`` block run in bash with this checkout's
``bio2haptic`` (``python -m bio2haptic``) first on the PATH; a ``python`` block runs as a
script. ``rig-sim`` runs in the background (as in a second terminal) until the page is done.
Every file a ``<!-- produces: ... -->`` marker names must then exist, and each page's
outputs are checked for what its text says of them.
"""

import hashlib
import json
import os
import re
import signal
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "docs" / "examples"
BLOCK = re.compile(r"(?:<!-- write: (?P<file>\S+) -->\n)?```(?P<lang>\w+)\n(?P<body>.*?)^```$", re.M | re.S)
PRODUCES = re.compile(r"<!-- produces: (.+?) -->")
STARVED = "stopped sending telemetry"  # the rig's watchdog ended a stream a loaded machine starved


def _blocks(text: str) -> list[tuple[str, str, str | None]]:
    return [(m["lang"], m["body"], m["file"]) for m in BLOCK.finditer(text)]


def _environment(bin_dir: Path) -> dict:
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONHOME"}
    environment.update(MPLBACKEND="Agg", PYTHONPATH=str(ROOT), PATH=f"{bin_dir}{os.pathsep}{environment['PATH']}")
    return environment


def _command(bin_dir: Path) -> None:
    script = bin_dir / "bio2haptic"
    script.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m bio2haptic "$@"\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)


class Starved(Exception):
    """Three streams in a row ended by the rig's watchdog: the machine, not the page, failed."""


def _run_line(line: str, folder: Path, environment: dict) -> subprocess.CompletedProcess:
    for _ in range(3):
        done = subprocess.run(["bash", "-c", line], cwd=folder, env=environment, capture_output=True, text=True,
                              timeout=300)
        if done.returncode != 1 or STARVED not in done.stderr:
            return done
        (folder / line.split("--record ")[1].split()[0]).unlink()  # as the page says: delete it, stream again
    raise Starved(done.stderr.strip()[-300:])


def run_page(page: Path, folder: Path) -> list[str]:
    """Run every block of ``page`` in ``folder``; the failures, each with its output's tail."""
    bin_dir = folder / ".bin"
    bin_dir.mkdir()
    _command(bin_dir)
    environment = _environment(bin_dir)
    rig, failures = None, []
    try:
        for lang, body, file in _blocks(page.read_text(encoding="utf-8")):
            if file is not None:
                (folder / file).write_text(body, encoding="utf-8")
            elif lang == "console":
                for line in (line[2:] for line in body.splitlines() if line.startswith("$ ")):
                    if line.startswith("bio2haptic rig-sim"):
                        rig = subprocess.Popen(["bash", "-c", f"exec {line}"], cwd=folder, env=environment,
                                               text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
                        first = rig.stdout.readline()
                        assert "listening" in first, f"rig-sim did not start: {first}"
                        continue
                    done = _run_line(line, folder, environment)
                    if done.returncode != 0:
                        failures.append(f"{line}\n  exit {done.returncode}: {(done.stderr or done.stdout)[-800:]}")
            elif lang == "python":
                done = subprocess.run([sys.executable, "-c", body], cwd=folder, env=environment,
                                      capture_output=True, text=True, timeout=300)
                if done.returncode != 0:
                    failures.append(f"python block:\n{body}\n  {done.stderr[-800:]}")
    finally:
        if rig is not None:
            rig.send_signal(signal.SIGINT)
            rig.wait(timeout=30)
            rig.stdout.close()
    for marker in PRODUCES.findall(page.read_text(encoding="utf-8")):
        failures += [f"{page.name} says it produces {name}, which is missing" for name in marker.split()
                     if not (folder / name).is_file()]
    return failures


def test_the_block_reader_sees_files_commands_and_scripts():
    text = ("<!-- write: a.toml -->\n```toml\nx = 1\n```\n\n```console\n$ bio2haptic cases\n```\n"
            "```python\nprint(1)\n```\n<!-- produces: a b -->\n")
    assert _blocks(text) == [("toml", "x = 1\n", "a.toml"), ("console", "$ bio2haptic cases\n", None),
                             ("python", "print(1)\n", None)]
    assert PRODUCES.findall(text) == ["a b"]


def test_a_failing_block_is_reported(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("```console\n$ bio2haptic render no_such_case\n```\n<!-- produces: missing.csv -->\n")
    (tmp_path / "run").mkdir()
    failures = run_page(page, tmp_path / "run")
    assert len(failures) == 2 and "exit 2" in failures[0] and "missing.csv" in failures[1]


def test_a_starved_stream_is_tried_three_times_then_reported(tmp_path):
    line = f"echo x >> tries; touch r.csv; echo '{STARVED} (watchdog)' >&2; exit 1  # --record r.csv"
    with pytest.raises(Starved, match="watchdog"):
        _run_line(line, tmp_path, dict(os.environ))
    assert (tmp_path / "tries").read_text() == "x\nx\nx\n" and not (tmp_path / "r.csv").exists()


def test_the_pages_are_the_three_examples_and_in_the_site():
    pages = sorted(path.name for path in EXAMPLES.glob("*.md"))
    assert pages == ["custom-tissue.md", "identify-from-sweeps.md", "stream-and-diagnose.md"]
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert all(f"examples/{name}" in nav for name in pages)


def test_custom_tissue_parameter_set(tmp_path):
    assert run_page(EXAMPLES / "custom-tissue.md", tmp_path) == []
    family = pd.read_csv(tmp_path / "compare" / "family.csv").set_index("case")
    soft, paper = family.plateau_Nmm["soft_infusion"], family.plateau_Nmm["infusion_medium"]
    assert paper / soft > 1.127  # more than one 12.7 % JND apart, as the page says
    report = json.loads((tmp_path / "compare" / "soft_infusion" / "report.json").read_text())
    used = report["provenance"]["parameters"]["infusion"]
    assert used["youngs_modulus_Pa"] == 1000.0 and used["permeability_m2"] == pytest.approx(4e-17, rel=1e-12)
    digest = hashlib.sha256((tmp_path / "soft_white_matter.toml").read_bytes()).hexdigest()
    assert digest in [entry["sha256"] for entry in report["provenance"]["inputs"].values()]


def test_stream_then_diagnose(tmp_path):
    try:
        failures = run_page(EXAMPLES / "stream-and-diagnose.md", tmp_path)
    except Starved as error:  # a real-time target has no such limit (docs/rig-protocol.md, "Timing, measured")
        pytest.skip(f"this machine starved three streams in a row, the rig's watchdog ended each: {error}")
    assert failures == []
    run = pd.read_csv(tmp_path / "run.csv")
    assert {"t_s", "T_ref_Nmm", "T_Nmm", "alpha"} <= set(run.columns) and len(run) > 1000
    diagnosis = json.loads((tmp_path / "diagnosis.json").read_text())
    assert diagnosis["kind"] == "actuator" and diagnosis["baseline"]["rmse_holdout"] > 0
    assert (tmp_path / "diagnosis.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_identify_from_sweeps(tmp_path):
    from bio2haptic.control.tables import HHCTables

    assert run_page(EXAMPLES / "identify-from-sweeps.md", tmp_path) == []
    tables = HHCTables.from_toml(tmp_path / "rig_tables.toml")
    assert tables.torque_max_Nmm > 290.0 and tables.rates_Nmm_s.size == 3  # the knob's range, three sweeps
    source = tomllib.loads((tmp_path / "rig_tables.toml").read_text())["meta"]["source"]
    assert "data/sweep_0.1Hz.csv" in source
    header = (tmp_path / "hhc_c" / "hhc.h").read_text()
    assert f"Tables: {source};" in header  # the C was made from these tables, not the model's
