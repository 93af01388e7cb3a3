"""diagnose-batch and sweep on dask.distributed: reports, tables, resuming, bad input.

A cluster as a lab runs one serves the module: a ``dask scheduler`` process and a ``dask worker``
process with two single-threaded workers, on loopback (stopped at its end); the commands reach
it through --scheduler. One
sweep starts (and closes) its own local cluster, as the commands do by default.
"""

import hashlib
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bio2haptic.batch import cluster as batch_cluster
from bio2haptic.batch.diagnose import TABLE_COLUMNS
from bio2haptic.batch.inputs import find_recordings
from bio2haptic.batch.sweep import Axis, sweep_points
from bio2haptic.cli import main

sys.path.insert(0, str(Path(__file__).parent))
from test_diagnose import damper_recording  # noqa: E402  (the diagnosis tests' recordings)

DURATION_S = 3.0  # a damper recording this long is diagnosed in about a second
TRUTHS = {"plain.csv": (), "lagging.csv": ("field_lag",), "hysteretic.csv": ("hysteresis",)}


# The cluster workers' environment: the profiler off as docs/batch.md says, and BLAS pools of two threads
# asked for, as a lab's environment may, which the commands set back to one.
WORKER_ENVIRON = {"DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False", "OPENBLAS_NUM_THREADS": "2",
                  "OMP_NUM_THREADS": "2"}


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """A scheduler and two workers as separate processes, started as docs/batch.md starts them on a cluster."""
    log = tmp_path_factory.mktemp("dask") / "scheduler.log"
    with open(log, "w") as sink:  # a file, not a pipe: a pipe nobody reads would block the scheduler
        started = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                                    "--dashboard-address", ":0"], stderr=sink)
    workers = None
    try:
        address = _scheduler_address(log)
        workers = subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "2", "--nthreads",
                                    "1", "--memory-limit", batch_cluster.WORKER_MEMORY, "--dashboard-address", ":0"],
                                   stderr=subprocess.DEVNULL,
                                   env={**os.environ, **WORKER_ENVIRON})
        from dask.distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        for process in (workers, started):
            if process is not None:
                process.terminate()
                process.wait(timeout=30)


def _scheduler_address(log: Path, timeout_s: float = 60.0) -> str:
    """The address a ``dask scheduler`` process logs ("Scheduler at: tcp://...")."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if "Scheduler at:" in line:
                return line.split("Scheduler at:", 1)[1].strip()
        time.sleep(0.2)
    raise RuntimeError(f"the dask scheduler did not start: {log.read_text()[-500:]}")


def _write_recording(path: Path, mechanisms, seed: int) -> None:
    table = damper_recording(mechanisms, seed=seed)
    table[table.t_s < DURATION_S].to_csv(path, index=False)


@pytest.fixture
def recordings(tmp_path):
    folder = tmp_path / "runs"
    folder.mkdir()
    for seed, (name, mechanisms) in enumerate(TRUTHS.items()):
        _write_recording(folder / name, mechanisms, seed)
    (folder / "broken.csv").write_text("t_s,F_N\n0.0,1.0\n0.001,2.0\n")  # no command, no motion
    (folder / "notes.txt").write_text("not a recording")
    return folder


def _table(out: Path) -> pd.DataFrame:
    table = pd.read_parquet(out / "diagnoses.parquet")
    assert table["file"].tolist() == pd.read_csv(out / "diagnoses.csv")["file"].tolist()
    return table.set_index(table["file"].map(lambda name: Path(name).name))


def test_a_folder_is_diagnosed_into_reports_and_one_table_and_a_bad_file_is_a_row(recordings, tmp_path, scheduler,
                                                                                   capsys, monkeypatch):
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")  # progress as lines, though the output is captured
    out = tmp_path / "batch"
    command = ["diagnose-batch", str(recordings), "--kind", "damper", "--out", str(out), "--scheduler", scheduler]
    assert main(command) == 1  # one recording failed
    captured = capsys.readouterr()
    assert "diagnosed 3, reused 0, failed 1" in captured.out
    assert "4 recordings: 0 reports up to date, 4 to diagnose on 2 workers" in captured.err
    assert "diagnosis 4/4" in captured.err and "ETA 0 s" in captured.err and "failed 1" in captured.err
    assert captured.err.strip().splitlines()[-1].startswith("bio2haptic diagnose-batch: error: 1 of 4 recordings")

    assert sorted(path.name for path in (out / "reports").iterdir()) == ["hysteretic.json", "lagging.json",
                                                                         "plain.json"]
    table = _table(out)
    assert list(table.columns) == list(TABLE_COLUMNS) and len(table) == 4
    broken = table.loc["broken.csv"]
    assert broken["status"] == "failed" and pd.isna(broken["verdict"])
    assert str(recordings / "broken.csv") in broken["error"] and "needs column(s)" in broken["error"]
    assert "bio2haptic-batch-" not in broken["error"]  # the worker's copy is not what the user knows
    for name, mechanisms in TRUTHS.items():
        row = table.loc[name]
        assert row["status"] == "diagnosed" and pd.isna(row["error"])
        assert row["verdict"] == ("+".join(mechanisms) or "none")
        assert row["sha256"] == hashlib.sha256((recordings / name).read_bytes()).hexdigest()
        report = json.loads((out / "reports" / f"{Path(name).stem}.json").read_text())
        assert report["verdict"] == row["verdict"]
        assert report["provenance"]["inputs"] == {"recording": {"path": str(recordings / name),
                                                                "sha256": row["sha256"]}}
        assert report["batch"]["kind"] == "damper"
        assert 0.0 < row["cpu_seconds"] == report["batch"]["cpu_seconds"]  # the worker's CPU time, measured
        assert row["rmse_nominal_holdout"] == pytest.approx(report["baseline"]["rmse_holdout"], rel=1e-12)
        assert row["rmse_unit"] == "N"
    lagging = table.loc["lagging.csv"]
    assert lagging["mechanisms"] == "field_lag"
    assert lagging["rmse_improved_holdout"] < lagging["rmse_nominal_holdout"]
    assert lagging["top_window_t_start_s"] < lagging["top_window_t_end_s"]
    assert 0.0 < lagging["top_window_share_of_error"] <= 1.0

    # a rerun reuses every up-to-date report and tries the broken file again
    before = {path.name: path.read_text() for path in (out / "reports").iterdir()}
    before_git = json.loads(before["hysteretic.json"])["provenance"]["git"]
    assert main(command) == 1
    captured = capsys.readouterr()
    assert "diagnosed 0, reused 3, failed 1" in captured.out
    assert "3 reports up to date, 1 to diagnose" in captured.err
    assert {path.name: path.read_text() for path in (out / "reports").iterdir()} == before
    table = _table(out)
    assert (table.drop(index="broken.csv")["status"] == "reused").all()
    assert table.loc["lagging.csv", "verdict"] == "field_lag"  # the table is rebuilt from the reports
    assert table.loc["lagging.csv", "cpu_seconds"] == json.loads(before["lagging.json"])["batch"]["cpu_seconds"]

    # a report that other code made (another commit) is diagnosed again
    stale = json.loads(before["hysteretic.json"])
    stale["provenance"]["git"] = {"commit": "0" * 40, "dirty": False}
    (out / "reports" / "hysteretic.json").write_text(json.dumps(stale))
    assert main(command) == 1
    assert "diagnosed 1, reused 2, failed 1" in capsys.readouterr().out
    assert json.loads((out / "reports" / "hysteretic.json").read_text())["provenance"]["git"] == before_git
    assert _table(out).loc["hysteretic.csv", "status"] == "diagnosed"

    # a recording whose file changed is diagnosed again; a fixed file now gets its report
    _write_recording(recordings / "plain.csv", ("field_lag",), seed=7)
    _write_recording(recordings / "broken.csv", (), seed=8)
    assert main(command) == 0
    assert "diagnosed 2, reused 2, failed 0" in capsys.readouterr().out
    table = _table(out)
    assert table.loc["plain.csv", "status"] == "diagnosed" and table.loc["plain.csv", "verdict"] == "field_lag"
    assert table.loc["broken.csv", "status"] == "diagnosed" and table.loc["broken.csv", "verdict"] == "none"
    assert table.loc["plain.csv", "sha256"] == hashlib.sha256((recordings / "plain.csv").read_bytes()).hexdigest()
    assert (out / "reports" / "plain.json").read_text() != before["plain.json"]
    assert (out / "reports" / "lagging.json").read_text() == before["lagging.json"]


def test_another_subject_is_not_reused_and_a_glob_selects_files(recordings, tmp_path, scheduler, capsys,
                                                               monkeypatch):
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")  # the counts are progress, shown as lines though captured
    out = tmp_path / "batch"
    pattern = str(recordings / "l*.csv")
    assert main(["diagnose-batch", pattern, "--kind", "damper", "--out", str(out), "--scheduler", scheduler]) == 0
    assert main(["diagnose-batch", pattern, "--kind", "actuator", "--out", str(out), "--scheduler", scheduler]) == 1
    captured = capsys.readouterr()
    assert "0 reports up to date, 1 to diagnose" in captured.err  # the damper report is not an actuator one
    table = _table(out)
    assert list(table.index) == ["lagging.csv"] and table.loc["lagging.csv", "status"] == "failed"
    assert "actuator recording needs column(s) ['T_Nmm']" in table.loc["lagging.csv", "error"]


def test_a_case_travels_to_the_workers_with_the_recording(tmp_path, scheduler, capsys):
    """The case file's bytes go with the task; a recording without the case kind's columns is a named error."""
    folder = tmp_path / "infusion"
    folder.mkdir()
    pd.DataFrame({"t_s": [0.0, 1.0, 2.0], "Q_m3_s": [1e-10] * 3}).to_csv(folder / "no_pressure.csv", index=False)
    out = tmp_path / "batch"
    assert main(["diagnose-batch", str(folder), "--case", "infusion_medium", "--out", str(out),
                 "--scheduler", scheduler]) == 1
    row = _table(out).loc["no_pressure.csv"]
    assert row["status"] == "failed"
    assert row["error"].startswith(f"{folder / 'no_pressure.csv'}: ")
    assert row["error"].endswith("infusion recording needs column(s) ['p_Pa']; has ['t_s', 'Q_m3_s']")


def test_finding_recordings(recordings, tmp_path):
    assert [path.name for path in find_recordings(recordings)] == ["broken.csv", "hysteretic.csv", "lagging.csv",
                                                                   "plain.csv"]
    assert [path.name for path in find_recordings(str(recordings / "*.txt"))] == ["notes.txt"]
    with pytest.raises(ValueError, match="no recordings found"):
        find_recordings(recordings, exclude=recordings)
    with pytest.raises(ValueError, match="no such folder or file"):
        find_recordings(tmp_path / "missing")


@pytest.mark.parametrize("arguments, words", [
    (["--kind", "damper", "--workers", "0"], "--workers must be a positive number"),
    (["--case", "full_procedure"], "a diagnosis takes an infusion or needle case"),
    (["--kind", "damper", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers sizes a local cluster"),
])
def test_bad_batch_input_is_one_line_before_any_cluster(recordings, tmp_path, capsys, arguments, words):
    out = tmp_path / "batch"
    assert main(["diagnose-batch", str(recordings), "--out", str(out), *arguments]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bio2haptic diagnose-batch: error: ") and words in lines[0]
    assert not out.exists()


def test_an_unreachable_scheduler_is_one_line(recordings, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(batch_cluster, "CONNECT_TIMEOUT_S", 1.0)
    assert main(["diagnose-batch", str(recordings), "--kind", "damper", "--out", str(tmp_path / "batch"),
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in lines[0]


def test_a_sweep_over_the_flow_rate_raises_the_plateau(tmp_path, scheduler, capsys, monkeypatch):
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")  # the counts are progress, shown as lines though captured
    out = tmp_path / "sweep"
    assert main(["sweep", "infusion_medium", "--vary", "Q=5e-11:1.5e-10:3", "--out", str(out),
                 "--scheduler", scheduler]) == 0
    table = pd.read_parquet(out / "sweep.parquet")
    assert table["flow_rate_m3_s"].to_numpy() == pytest.approx([5e-11, 1e-10, 1.5e-10], rel=1e-12)
    assert np.all(np.diff(table["plateau_Nmm"]) > 0.0)
    assert (table["peak_Nmm"] >= table["plateau_Nmm"]).all()
    assert table["error"].isna().all()
    assert {"check_range", "check_feasibility", "verdict"} <= set(table.columns)
    assert "rmse_Nmm" not in table and "check_fidelity" not in table  # no closed loop without --render
    assert pd.read_csv(out / "sweep.csv")["plateau_Nmm"].to_numpy() == pytest.approx(table["plateau_Nmm"], rel=1e-9)
    record = json.loads((out / "sweep.json").read_text())
    assert record["points"] == 3 and record["axes"][0]["name"] == "flow_rate_m3_s"
    assert (out / "sweep.png").stat().st_size > 10_000
    assert "point 3/3" in capsys.readouterr().err
    assert main(["sweep", "infusion_medium", "--vary", "Q=5e-11:1.5e-10:3", "--out", str(out),
                 "--scheduler", scheduler]) == 2  # outputs are kept without --force


def test_a_rendered_two_parameter_sweep_on_its_own_local_cluster(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "infusion_low", "--vary", "Q=5e-11:1e-10:2", "--vary", "kappa=5e-18:2e-17:2:log",
                 "--render", "--workers", "1", "--out", str(out)]) == 0
    table = pd.read_parquet(out / "sweep.parquet")
    assert len(table) == 4 and table["error"].isna().all()
    assert (table["rmse_Nmm"] > 0.0).all() and table["check_fidelity"].isin(["pass", "warn", "fail"]).all()
    by_point = table.set_index(["flow_rate_m3_s", "permeability_m2"])["plateau_Nmm"]
    assert by_point[(1e-10, 5e-18)] > by_point[(5e-11, 5e-18)]  # more flow, more pressure
    assert by_point[(5e-11, 5e-18)] > by_point[(5e-11, 2e-17)]  # more permeable tissue, less pressure
    assert (out / "sweep.png").stat().st_size > 10_000


@pytest.mark.parametrize("vary, words", [
    (["Qx=1e-10:2e-10:3"], "allowed: Q, kappa, flow_rate_m3_s, permeability_m2, fluid_viscosity_Pa_s"),
    (["Q=2e-10:1e-10:3"], "START must be below STOP"),
    (["Q=1e-10:2e-10:1"], "N must be at least 2 points"),
    (["Q=1e-10:2e-10:x"], "N must be a whole number"),
    (["kappa=0:1e-17:3:log"], "a log range needs START > 0"),
    (["kappa=1e-18:1e-13:3"], "1e-13 is out of range"),
    (["Q=1e-10:2e-10"], "needs N"),
    (["Q=1e-10:2e-10:101", "kappa=1e-18:1e-17:100"], "10100 points; at most 10000"),
    (["Q=1e-10:2e-10:3", "flow_rate_m3_s=1e-10:2e-10:3"], "names flow_rate_m3_s more than once"),
])
def test_bad_vary_is_refused_in_one_line(tmp_path, capsys, vary, words):
    arguments = ["sweep", "infusion_medium", "--out", str(tmp_path / "sweep")]
    for item in vary:
        arguments += ["--vary", item]
    assert main(arguments) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bio2haptic sweep: error: ") and words in lines[0], lines
    assert not (tmp_path / "sweep").exists()


def test_a_needle_case_offers_its_motion_not_the_pump(tmp_path, capsys):
    assert main(["sweep", "needle_fast", "--vary", "Q=1e-10:2e-10:3", "--out", str(tmp_path / "s")]) == 2
    line = capsys.readouterr().err.strip()
    assert "not a parameter of the needle case 'needle_fast'; allowed: depth_m, speed_m_s" in line


def test_latin_hypercube_has_one_point_in_every_stratum_of_every_axis():
    axes = [Axis("flow_rate_m3_s", 5e-11, 1.5e-10, None, False), Axis("permeability_m2", 1e-18, 1e-16, None, True)]
    points = sweep_points(axes, samples=8, seed=3)
    assert len(points) == 8
    linear = (points["flow_rate_m3_s"] - 5e-11) / 1e-10
    logarithmic = np.log(points["permeability_m2"] / 1e-18) / np.log(100.0)
    for unit in (linear, logarithmic):
        assert sorted(np.floor(unit * 8).astype(int)) == list(range(8))
    assert sweep_points(axes, samples=8, seed=3).equals(points)  # the seed fixes the design
    assert not sweep_points(axes, samples=8, seed=4).equals(points)


def test_three_parameters_give_a_pair_plot(tmp_path, scheduler):
    out = tmp_path / "sweep3"
    assert main(["sweep", "infusion_medium", "--vary", "Q=5e-11:1.5e-10", "--vary", "kappa=1e-18:1e-16:log",
                 "--vary", "youngs_modulus_Pa=1000:4000", "--samples", "6", "--out", str(out),
                 "--scheduler", scheduler]) == 0
    assert len(pd.read_parquet(out / "sweep.parquet")) == 6
    from matplotlib.image import imread

    image = imread(out / "sweep.png")
    assert image.shape[0] > 800 and abs(image.shape[1] / image.shape[0] - 1.0) < 0.3  # a square grid of panels


def test_a_sweeps_axes_are_labelled_in_words_with_units_and_plain_ticks():
    from bio2haptic.batch.sweep import _scale, axis_label
    from bio2haptic.plots import new_figure

    grid = Axis("flow_rate_m3_s", 5e-11, 1.5e-10, 3, False).values()
    assert grid.tolist() == [5e-11, 1e-10, 1.5e-10]  # not 9.999999999999999e-11
    assert axis_label("flow_rate_m3_s") == "peak flow Q [m³/s]"
    assert axis_label("permeability_m2") == "permeability κ [m²]"
    assert axis_label("speed_m_s") == "insertion speed [m/s]"
    assert axis_label("line_compliance_m3_Pa") == "line_compliance_m3_Pa"  # no label: its name, which ends in its unit
    figure, axis = new_figure(figsize=(4.0, 3.0))
    axis.plot([5e-11, 1.5e-10], [1.0, 2.0])
    _scale(axis, "x", Axis("flow_rate_m3_s", 5e-11, 1.5e-10, 3, False))
    figure.canvas.draw()
    assert axis.xaxis.get_offset_text().get_text() == ""  # no '1e-10' at the axis' end to multiply by
    assert "1e-10" in [label.get_text() for label in axis.get_xticklabels()]


def _manifest(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(["recording,holdout,kind,case", *rows]) + "\n")
    return path


def test_a_manifest_gives_each_recording_its_holdout_and_subject(tmp_path, scheduler, capsys, monkeypatch):
    """Each row's held-out recording scores its candidates exactly as ``diagnose --holdout`` does."""
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")  # the warm-up line is progress, shown as lines though captured
    from bio2haptic.diagnose.report import run_diagnosis

    folder = tmp_path / "runs"
    folder.mkdir()
    _write_recording(folder / "lagging.csv", ("field_lag",), seed=1)
    damper_recording(("field_lag",), frequency_Hz=1.7, seed=2).to_csv(folder / "lagging_ramp.csv", index=False)
    _write_recording(folder / "plain.csv", (), seed=3)
    manifest = _manifest(folder / "manifest.csv", ["lagging.csv,lagging_ramp.csv,damper,",
                                                    "plain.csv,,,",  # the command's --kind
                                                    "plain.csv,,actuator,".replace("plain", "plain_copy")])
    (folder / "plain_copy.csv").write_bytes((folder / "plain.csv").read_bytes())
    out = tmp_path / "batch"
    command = ["diagnose-batch", "--manifest", str(manifest), "--kind", "damper", "--out", str(out),
               "--scheduler", scheduler]
    assert main(command) == 1  # the actuator row fails: a damper file has no torque
    assert "workers warmed up in" in capsys.readouterr().err
    table = _table(out)
    assert list(table.index) == ["lagging.csv", "plain.csv", "plain_copy.csv"]  # the manifest's order
    assert "actuator recording needs column(s) ['T_Nmm']" in table.loc["plain_copy.csv", "error"]
    lagging = table.loc["lagging.csv"]
    alone = run_diagnosis(folder / "lagging.csv", kind="damper", holdout=folder / "lagging_ramp.csv")
    assert lagging["verdict"] == alone.verdict == "field_lag"
    assert lagging["holdout"] == str(folder / "lagging_ramp.csv")
    assert lagging["rmse_nominal_holdout"] == pytest.approx(alone.baseline.rmse_holdout, rel=1e-9)
    assert lagging["rmse_improved_holdout"] == pytest.approx(alone.improved.rmse_holdout, rel=1e-9)
    report = json.loads((out / "reports" / "lagging.json").read_text())
    ramp_sha = hashlib.sha256((folder / "lagging_ramp.csv").read_bytes()).hexdigest()
    assert report["provenance"]["inputs"]["holdout"] == {"path": str(folder / "lagging_ramp.csv"), "sha256": ramp_sha}
    assert report["batch"]["holdout"] == str(folder / "lagging_ramp.csv")
    assert pd.isna(table.loc["plain.csv", "holdout"]) and table.loc["plain.csv", "verdict"] == "none"

    # a changed held-out recording is diagnosed again; the others are reused
    damper_recording(("field_lag",), frequency_Hz=1.5, seed=4).to_csv(folder / "lagging_ramp.csv", index=False)
    assert main(command) == 1
    assert "diagnosed 1, reused 1, failed 1" in capsys.readouterr().out
    assert _table(out).loc["lagging.csv", "status"] == "diagnosed"


@pytest.mark.parametrize("rows, words", [
    (["plain.csv,,,"], "line 2: give --kind infusion|needle|actuator|damper or --case CASE"),
    (["plain.csv,missing.csv,damper,"], "line 2: holdout " ),
    (["plain.csv,,damper,infusion_medium"], "line 2: give kind or case, not both"),
    (["plain.csv,,damper,", "plain.csv,,spring,"], "line 3: --kind must be one of"),
    ([], "no rows"),
])
def test_a_bad_manifest_is_one_line_before_any_cluster(tmp_path, capsys, rows, words):
    (tmp_path / "plain.csv").write_text("t_s,F_N\n0.0,1.0\n")
    manifest = _manifest(tmp_path / "manifest.csv", rows)
    out = tmp_path / "batch"
    assert main(["diagnose-batch", "--manifest", str(manifest), "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bio2haptic diagnose-batch: error: manifest ") and words in lines[0]
    assert not out.exists()


def test_a_manifest_column_that_is_not_known_is_refused(tmp_path, capsys):
    (tmp_path / "m.csv").write_text("recording,hold_out\nplain.csv,x.csv\n")
    assert main(["diagnose-batch", "--manifest", str(tmp_path / "m.csv"), "--kind", "damper"]) == 2
    assert "unknown column(s) ['hold_out']" in capsys.readouterr().err
    assert main(["diagnose-batch", str(tmp_path), "--manifest", str(tmp_path / "m.csv"), "--kind", "damper"]) == 2
    assert "or --manifest FILE.csv (one of them)" in capsys.readouterr().err


# Probes run on the workers through the builtin eval: a function of this module would import it there,
# and with it the diagnosis, before any warm-up.
DIAGNOSIS_LOADED = "'bio2haptic.diagnose.report' in __import__('sys').modules"
KNOBS = "getattr(__import__('sys').modules.get('bio2haptic.knob'), '_knob', None) and " \
        "__import__('sys').modules['bio2haptic.knob']._knob.cache_info().currsize"


def test_workers_are_warmed_up_also_those_that_join_later():
    from dask.distributed import Client, LocalCluster

    from bio2haptic.batch.warmup import warm_up

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        client.wait_for_workers(1, timeout=120)
        assert list(client.run(eval, DIAGNOSIS_LOADED).values()) == [False]
        assert warm_up(client, "diagnosis") > 0.0
        assert list(client.run(eval, DIAGNOSIS_LOADED).values()) == [True]
        cluster.scale(2)
        client.wait_for_workers(2, timeout=120)
        deadline = time.monotonic() + 60.0  # the plugin runs as the worker registers; give its answer time
        while sorted(client.run(eval, DIAGNOSIS_LOADED).values()) != [True, True] and time.monotonic() < deadline:
            time.sleep(0.5)
        assert list(client.run(eval, DIAGNOSIS_LOADED).values()) == [True, True]  # the joiner was warmed up too
        warm_up(client, "sweep", actuator="mrf_knob")  # replaces the diagnosis warm-up; builds the knob on both
        assert list(client.run(eval, KNOBS).values()) == [1, 1]


POOLS = "[pool['num_threads'] for pool in __import__('threadpoolctl').threadpool_info()]"
PROFILER = "__import__('dask').config.get('distributed.worker.profile.enabled')"


def test_the_commands_local_workers_run_one_thread_and_blas_pools_at_one(monkeypatch):
    """Also when the command's environment asks for two: a value there wins over Dask's own default of one."""
    from bio2haptic.batch.threads import THREAD_VARIABLES

    for name in THREAD_VARIABLES:
        monkeypatch.setenv(name, "2")
    with batch_cluster.dask_client(workers=2) as client:  # the cluster the commands build
        client.wait_for_workers(2, timeout=120)
        deadline = time.monotonic() + 60.0  # a worker that registered late runs the plugin as it registers
        while any(set(counts) != {1} for counts in client.run(eval, POOLS).values()) and time.monotonic() < deadline:
            time.sleep(0.5)
        pools = client.run(eval, POOLS)
        assert len(pools) == 2 and all(counts and set(counts) == {1} for counts in pools.values()), pools
        workers = client.scheduler_info(n_workers=-1)["workers"].values()
        assert [worker["nthreads"] for worker in workers] == [1, 1]
        assert list(client.run(eval, PROFILER).values()) == [False, False]


# the environment a worker process started with (later changes to os.environ do not show here)
STARTED_WITH = "b'OPENBLAS_NUM_THREADS=2' in open('/proc/self/environ', 'rb').read().split(b'\\0')"


def test_a_clusters_workers_get_their_blas_pools_at_one_thread(scheduler):
    with batch_cluster.dask_client(scheduler) as client:
        asked = list(client.run(eval, STARTED_WITH).values())
        pinned = list(client.run(eval, POOLS).values())
        profiler = list(client.run(eval, PROFILER).values())
    assert asked == [True, True]  # the workers started asking for two threads
    assert len(pinned) == 2 and all(counts and set(counts) == {1} for counts in pinned), pinned
    assert profiler == [False, False]


def test_blind_cases_through_a_manifest_score_as_they_do_in_process(tmp_path, scheduler):
    """The blind benchmark's files, manifest and reports give the results of run_case (verdict, IoU, ratio)."""
    from dask.distributed import Client

    from bio2haptic.batch.diagnose import diagnose_batch, report_path
    from bio2haptic.benchmarks.blind import case_result, cases, run_case
    from bio2haptic.benchmarks.blind_files import case_name, write_case, write_manifest

    dampers = [case for case in cases() if case.kind == "damper"]
    chosen = [dampers[0], next(case for case in dampers if case.label == ("field_lag",) and case.snr == 4.0)]
    windows = [write_case(case, tmp_path) for case in chosen]
    with Client(scheduler, timeout="30s") as client:
        diagnose_batch(None, tmp_path / "batch", client=client, manifest=write_manifest(tmp_path, chosen),
                       progress_stream=io.StringIO())
    for case, window in zip(chosen, windows):
        report = json.loads(report_path(tmp_path / "batch", tmp_path / f"{case_name(case)}.parquet").read_text())
        through_batch, in_process = case_result(case, window, report), run_case(case)
        assert through_batch["verdict"] == in_process["verdict"]
        assert through_batch["holdout_ratio"] == pytest.approx(in_process["holdout_ratio"], rel=1e-12)
        if in_process["iou"] is None:  # a null: no effect window to overlap
            assert through_batch["iou"] is None
        else:  # the effect window kept through the JSON report
            assert through_batch["iou"] == pytest.approx(in_process["iou"], rel=1e-12)
    assert in_process["verdict"] == "field_lag" and in_process["holdout_ratio"] < 1.0
    assert in_process["iou"] > 0.5  # located where the field lag acts
