"""Commands that write several files write all of them or none; figure formats follow the file name."""

import errno
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bio2haptic import atomic, plots, pipeline
from bio2haptic.actuator.damper import damper_force
from bio2haptic.cases import load_case
from bio2haptic.cli import main
from bio2haptic.diagnose import report as diagnosis_report
from bio2haptic.diagnose.subjects import DamperSubject
from kernel.validation import ParameterError

JPEG, PNG = b"\xff\xd8\xff", b"\x89PNG"


def everything(folder):
    return sorted(str(path.relative_to(folder)) for path in folder.rglob("*"))


def no_staging_left(folder):
    return not any(atomic.STAGING_SUFFIX in path.name for path in folder.rglob("*"))


def fail(*args, **kwargs):
    raise RuntimeError("the figure could not be drawn")


@pytest.fixture(scope="module")
def damper_csv(tmp_path_factory):
    subject = DamperSubject()
    t = np.arange(0.0, 4.0, 1e-3)
    x = 0.01 * np.sin(2 * np.pi * t)
    command = 0.3 + 0.3 * (np.sin(np.pi * t) > 0)
    force = damper_force(subject.parameters, (), t, command, x, np.gradient(x, t))
    force = force + np.random.default_rng(0).normal(0.0, 15.0, t.size)
    path = tmp_path_factory.mktemp("recording") / "damper.csv"
    pd.DataFrame({"t_s": t, "i_A": command, "x_m": x, "F_N": force}).to_csv(path, index=False)
    return path


def test_identify_leaves_no_tables_when_the_figure_fails(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plots, "identification_figure", fail)
    out, figure = tmp_path / "tables.toml", tmp_path / "figures" / "sweeps.png"
    assert main(["identify", "--model", "--out", str(out), "--figure", str(figure)]) == 2
    assert "the figure could not be drawn" in capsys.readouterr().err
    assert everything(tmp_path) == []


def test_identify_figure_under_a_file_fails_cleanly(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    out = tmp_path / "tables.toml"
    assert main(["identify", "--model", "--out", str(out), "--figure", str(tmp_path / "notes.txt" / "f.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "notes.txt is a file, not a folder" in err
    assert everything(tmp_path) == ["notes.txt"]


def test_identify_writes_a_real_jpeg_and_refuses_unknown_formats(tmp_path, capsys):
    out, figure = tmp_path / "tables.toml", tmp_path / "sweeps.jpg"
    assert main(["identify", "--model", "--out", str(out), "--figure", str(figure)]) == 0
    assert figure.read_bytes()[:3] == JPEG and out.read_text().startswith("#")
    capsys.readouterr()
    assert main(["identify", "--model", "--out", str(tmp_path / "t2.toml"), "--figure", str(tmp_path / "f.bmp")]) == 2
    assert capsys.readouterr().err == (f"bio2haptic identify: error: figure {tmp_path / 'f.bmp'}: unknown format "
                                       "'.bmp'; use one of .png, .pdf, .svg, .jpg, .jpeg\n")
    assert not (tmp_path / "t2.toml").exists()


def test_diagnose_leaves_no_report_when_the_figure_fails(tmp_path, damper_csv, monkeypatch, capsys):
    monkeypatch.setattr(diagnosis_report, "diagnosis_figure", fail)
    report, figure = tmp_path / "report.json", tmp_path / "diagnosis.png"
    assert main(["diagnose", str(damper_csv), "--kind", "damper", "--json", str(report), "--figure",
                 str(figure)]) == 2
    assert "the figure could not be drawn" in capsys.readouterr().err
    assert everything(tmp_path) == []


def test_diagnose_figure_format_follows_the_name(tmp_path, damper_csv, capsys):
    report, figure = tmp_path / "report.json", tmp_path / "diagnosis.jpeg"
    assert main(["diagnose", str(damper_csv), "--kind", "damper", "--json", str(report), "--figure",
                 str(figure)]) == 0
    assert figure.read_bytes()[:3] == JPEG and json.loads(report.read_text())["kind"] == "damper"
    assert main(["diagnose", str(damper_csv), "--kind", "damper", "--figure", str(tmp_path / "d.gif")]) == 2
    assert "unknown format '.gif'" in capsys.readouterr().err


def test_render_leaves_no_folder_when_the_figure_fails(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plots, "render_figure", fail)
    assert main(["render", "needle_fast", "--out", str(tmp_path / "rendered")]) == 2
    assert "the figure could not be drawn" in capsys.readouterr().err
    assert everything(tmp_path) == []


def test_a_family_is_written_whole_or_not_at_all(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plots, "family_figure", fail)
    assert main(["render", "needle_slow", "needle_fast", "--out", str(tmp_path / "family")]) == 2
    assert everything(tmp_path) == []
    monkeypatch.undo()
    assert main(["render", "needle_slow", "needle_fast", "--out", str(tmp_path / "family")]) == 0
    cases = ("needle_fast", "needle_slow")
    assert everything(tmp_path / "family") == sorted(["family.csv", "family.png", *cases]
                                                     + [f"{case}/{name}" for case in cases
                                                        for name in pipeline.RENDER_OUTPUTS])
    assert no_staging_left(tmp_path)


def test_pwm_study_and_export_c_leave_nothing_when_a_write_fails(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plots, "pwm_study_figure", fail)
    assert main(["pwm-study", "--out", str(tmp_path / "study")]) == 2
    real_write_text = Path.write_text

    def disk_full_at_the_last_file(self, text, *args, **kwargs):
        if self.name == "example_main.c":
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real_write_text(self, text, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", disk_full_at_the_last_file)
    assert main(["export-c", "--out", str(tmp_path / "c")]) == 2
    assert everything(tmp_path) == []


def test_an_empty_or_single_family_is_refused(tmp_path):
    with pytest.raises(ParameterError, match="at least two cases, got 0"):
        pipeline.render_family([])
    with pytest.raises(ParameterError, match="at least two cases, got 1"):
        pipeline.render_family([load_case("needle_fast")])
    assert everything(tmp_path) == []


def test_an_unknown_controller_is_named(tmp_path):
    with pytest.raises(ParameterError, match="controller must be one of hhc, ffpi, pid, got 'bogus'"):
        pipeline.render(load_case("needle_fast"), controller="bogus")
    assert everything(tmp_path) == []
