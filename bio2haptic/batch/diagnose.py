"""Diagnose a folder of recordings (or a manifest's) on a Dask cluster: one JSON report each and one table.

What is diagnosed, against which subject and held-out recording, is :mod:`.inputs`' job.
Each recording (and its held-out one) is read on this machine, hashed (sha256) and sent to
a worker as bytes, with the case file's bytes when the subject is a case: the workers need
bio2haptic, not this machine's files. Each worker is warmed up first (:mod:`.warmup`). Reports are written here as the results come back, each in one
atomic step (:mod:`bio2haptic.atomic`), so a batch that is stopped keeps every report it
finished. A rerun reuses a report whose recording and subject are unchanged (same sha256
of the recording, of its held-out recording and of the case file, same kind or case) and that the
same code made (same package version and git commit, see :func:`_code`), and diagnoses the
rest; a recording that cannot be diagnosed (a bad file) is a row with its error in the
table and no report, so the next run tries it again.

Outputs in ``out``::

    reports/NAME.json      the diagnosis report (docs/diagnosis.md) with "provenance" and "batch"
    diagnoses.parquet      one row per recording (columns: TABLE_COLUMNS)
    diagnoses.csv          the same table as CSV
"""

from __future__ import annotations

import contextlib
import hashlib
import io as text_io
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from bio2haptic import atomic, interrupts
from bio2haptic.cases import load_case
from bio2haptic.provenance import git_state, package_version, provenance
from kernel.validation import ParameterError

from ..progress import Progress
from .cluster import worker_count
from .inputs import Job, plan_jobs

REPORTS = "reports"
TABLE = "diagnoses"  # diagnoses.parquet and diagnoses.csv
UNITS = {"infusion": "Pa", "needle": "N", "actuator": "N mm", "damper": "N"}
TABLE_COLUMNS = ("file", "holdout", "sha256", "status", "kind", "verdict", "mechanisms", "rmse_unit", "rmse_nominal_fit",
                 "rmse_nominal_holdout", "rmse_improved_holdout", "top_window_t_start_s", "top_window_t_end_s",
                 "top_window_phase", "top_window_regime", "top_window_share_of_error", "seconds", "cpu_seconds", "report",
                 "error")
IN_FLIGHT_PER_WORKER = 2  # recordings sent ahead of the workers, so memory stays bounded


@dataclass(frozen=True)
class BatchResult:
    """What a batch diagnosis produced.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per recording (``TABLE_COLUMNS``): status, verdict, error, timings, report path.
    files : tuple of Path
        ``diagnoses.parquet`` and ``diagnoses.csv``.
    diagnosed, reused, failed : int
        Recordings diagnosed in this run, whose earlier report was still valid, that failed.
    """

    table: pd.DataFrame
    files: tuple[Path, ...]  # the two tables
    diagnosed: int
    reused: int
    failed: int


def report_path(out: Path, recording: Path) -> Path:
    """Where the report of ``recording`` goes: ``OUT/reports/STEM.json``.

    Parameters
    ----------
    out : Path
        The batch's output folder.
    recording : Path
        The recording file.

    Returns
    -------
    Path
    """
    return Path(out) / REPORTS / f"{recording.stem}.json"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _one_line(error: BaseException) -> str:
    message = "; ".join(line.strip() for line in str(error).splitlines() if line.strip())
    if isinstance(error, (ValueError, RuntimeError)):  # ParameterError, a solver that did not converge
        return message or type(error).__name__
    return f"{type(error).__name__}: {message}" if message else type(error).__name__


def _write_inputs(folder: Path, subfolder: str, item: tuple[str, bytes] | None) -> Path | None:
    """A (name, bytes) input written into the task's folder; None for None."""
    if item is None:
        return None
    path = Path(folder) / subfolder / item[0]
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(item[1])
    return path


def diagnose_bytes(name: str, data: bytes, *, kind: str | None, case: tuple[str, bytes] | None,
                   holdout: tuple[str, bytes] | None = None, shown: str | None = None,
                   holdout_shown: str | None = None) -> dict:
    """Diagnose one recording given as its file's name and bytes (a worker's task).

    Parameters
    ----------
    name : str
        The recording's file name (its suffix chooses the format).
    data : bytes
        The file's contents.
    kind : str, optional
        ``--kind``: the kind's base model.
    case : (str, bytes), optional
        ``--case``: the case file's name and contents.
    holdout : (str, bytes), optional
        A held-out recording's file name and contents (``diagnose --holdout``).
    shown, holdout_shown : str, optional
        How an error message names the recording and the held-out one (default their names).

    Returns
    -------
    dict
        ``report`` (the report with the worker's provenance, no inputs yet) or None,
        ``error`` (one line) or None, ``seconds`` [s], ``cpu_seconds``: the worker process's CPU
        time meanwhile [s] (all its threads; far below ``seconds`` when it waited for a core).
    """
    from bio2haptic.diagnose.report import report_dict, run_diagnosis
    from bio2haptic.tissue import case_parameters

    started, cpu_started = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory(prefix="bio2haptic-batch-") as folder:
        recording = _write_inputs(folder, "recording", (name, data))
        case_path = _write_inputs(folder, "case", case)
        holdout_path = _write_inputs(folder, "holdout", holdout)
        try:
            with contextlib.redirect_stderr(text_io.StringIO()):
                d = run_diagnosis(recording, case=case_path, kind=kind, holdout=holdout_path)
                parameters = case_parameters(load_case(case_path)) if case_path is not None else None
        except Exception as error:  # one recording's failure is a row of the table, never the end of the batch
            message = _one_line(error).replace(str(recording), shown or name)
            for path, item, label in ((case_path, case, None), (holdout_path, holdout, holdout_shown)):
                if path is not None:
                    message = message.replace(str(path), label or item[0])
            return {"report": None, "error": message, "seconds": time.perf_counter() - started,
                    "cpu_seconds": time.process_time() - cpu_started}
    report = report_dict(d, provenance(inputs={}, parameters=parameters, seed=None))
    return {"report": report, "error": None, "seconds": time.perf_counter() - started,
            "cpu_seconds": time.process_time() - cpu_started}


def _code() -> dict:
    """Which code makes the reports: its package version and git state (:mod:`bio2haptic.provenance`).

    A report from other code is diagnosed again: another commit may name another mechanism or
    write fields the old report lacks. Two runs of a checkout with uncommitted changes look the
    same (``dirty``), so after changing code without committing, use ``--force``.
    """
    return {"version": package_version(), "git": git_state()}


def _reusable(path: Path, sha: str, holdout_sha: str | None, subject: dict, code: dict) -> dict | None:
    """The report at ``path`` if the same ``code`` diagnosed these recordings (sha256) against the same subject."""
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
        made_by = {key: report["provenance"][key] for key in code}
        inputs = report["provenance"]["inputs"]
        recorded = inputs["recording"]["sha256"]
        held_out = (inputs.get("holdout") or {}).get("sha256")
        batch = report["batch"]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    same = recorded == sha and held_out == holdout_sha and made_by == code
    same = same and all(batch.get(key) == subject[key] for key in ("kind", "case", "case_sha256"))
    return report if same else None


def _row(job: Job, sha: str | None, status: str, report: dict | None, error: str | None,
         seconds: float, out: Path, cpu_seconds: float = math.nan) -> dict:
    nan = math.nan
    row = dict.fromkeys(TABLE_COLUMNS)
    row.update(file=str(job.recording), holdout=None if job.holdout is None else str(job.holdout), sha256=sha,
               status=status, error=error, seconds=round(seconds, 3), cpu_seconds=round(cpu_seconds, 3),
               rmse_nominal_fit=nan,
               rmse_nominal_holdout=nan, rmse_improved_holdout=nan, top_window_t_start_s=nan,
               top_window_t_end_s=nan, top_window_share_of_error=nan)
    if report is None:
        return row
    improved = report.get("improved")
    windows = report.get("mismatch") or []
    top = max(windows, key=lambda window: window["share_of_error"]) if windows else None
    row.update(kind=report["kind"], verdict=report["verdict"],
               mechanisms="+".join(improved["mechanisms"]) if improved else "", rmse_unit=UNITS[report["kind"]],
               rmse_nominal_fit=report["baseline"]["rmse_fit"], rmse_nominal_holdout=report["baseline"]["rmse_holdout"],
               rmse_improved_holdout=improved["rmse_holdout"] if improved else nan,
               seconds=report.get("seconds", seconds), report=str(report_path(out, job.recording)),
               cpu_seconds=round(report["batch"].get("cpu_seconds", cpu_seconds), 3))
    if top is not None:
        row.update(top_window_t_start_s=top["t_start_s"], top_window_t_end_s=top["t_end_s"],
                   top_window_phase=top["phase"], top_window_regime=top["regime"],
                   top_window_share_of_error=top["share_of_error"])
    return row


def _write_report(path: Path, report: dict) -> None:
    with atomic.outputs() as staging:
        staging.file(path).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")


def _finished(job: Job, sha: str, holdout_sha: str | None, outcome: dict, rows: dict, progress: Progress,
              out: Path) -> None:
    """The row of a returned diagnosis, and its report written with the inputs' provenance."""
    report = outcome["report"]
    if report is None:
        rows[job.recording] = _row(job, sha, "failed", None, outcome["error"], outcome["seconds"], out,
                                   outcome["cpu_seconds"])
        progress.step(job.recording.name, "failed")
        return
    inputs = {"recording": {"path": str(job.recording), "sha256": sha}}
    if job.holdout is not None:
        inputs["holdout"] = {"path": str(job.holdout), "sha256": holdout_sha}
    if job.subject["case"] is not None:
        inputs["case"] = {"path": job.subject["case_file"], "sha256": job.subject["case_sha256"]}
    report["provenance"]["inputs"] = inputs
    report["batch"] = {"recording": str(job.recording),
                       **({} if job.holdout is None else {"holdout": str(job.holdout)}), **job.subject,
                       "cpu_seconds": round(outcome["cpu_seconds"], 3)}
    _write_report(report_path(out, job.recording), report)
    rows[job.recording] = _row(job, sha, "diagnosed", report, None, outcome["seconds"], out)
    progress.step(job.recording.name, "diagnosed")


def _gather(completed, sent: dict, send_next, rows: dict, progress: Progress, out: Path) -> None:
    """Write each report as its diagnosis returns, and send the next recording."""
    for future in completed:
        job, sha, holdout_sha, when = sent.pop(future)
        try:
            outcome = future.result()
        except Exception as error:  # the worker died or could not run the task
            outcome = {"report": None, "error": f"worker failed: {_one_line(error)}",
                       "seconds": time.perf_counter() - when, "cpu_seconds": math.nan}
        finally:
            future.release()
        send_next()
        _finished(job, sha, holdout_sha, outcome, rows, progress, out)


def _too_long(job: Job) -> str | None:
    """Why a recording (or its held-out one) is too long for a whole diagnosis, or None.

    A batch diagnoses whole recordings: a longer one is diagnosed alone, in part or averaged.
    """
    from bio2haptic.diagnose.recording import MAX_ROWS, smallest_block
    from bio2haptic.io import table_rows

    for path in (job.recording, job.holdout):
        try:
            rows = None if path is None else table_rows(path, "recording")
        except ParameterError:
            continue  # the worker names what is wrong with the file, as for any other bad file
        if rows is not None and rows > MAX_ROWS:
            return (f"{path}: {rows} rows are more than a diagnosis reads (at most {MAX_ROWS}); diagnose it "
                    f"alone with bio2haptic diagnose {path} --window START:END [s] or --decimate N "
                    f"(N >= {smallest_block(rows)})")
    return None


def _file_sha(path: Path | None) -> str | None:
    return None if path is None else _sha256(path)


def diagnose_batch(source, out: str | Path, *, client, kind: str | None = None, case: str | None = None,
                   manifest: str | Path | None = None, force: bool = False, progress_stream=None) -> BatchResult:
    """Diagnose every recording of ``source`` (or of ``manifest``) on the Dask ``client``'s cluster.

    Parameters
    ----------
    source : str or Path or None
        A folder, a glob pattern or a file (see :func:`.inputs.find_recordings`); None with
        ``manifest``.
    out : str or Path
        The batch's folder: ``reports/``, ``diagnoses.parquet``, ``diagnoses.csv``.
    client : dask.distributed.Client
        Where the diagnoses run (see :func:`bio2haptic.batch.cluster.dask_client`).
    kind, case : str, optional
        The subject, as ``bio2haptic diagnose --kind`` or ``--case`` (one of them; with a
        manifest, of the rows that name none).
    manifest : str or Path, optional
        A CSV of recordings, held-out recordings and subjects (see :mod:`.inputs`).
    force : bool
        Diagnose every recording again, even one whose report is up to date.
    progress_stream : file, optional
        Where the progress goes (default stderr; shown only on a terminal, see bio2haptic.progress).

    Returns
    -------
    BatchResult
        The table (one row per recording, in file or manifest order) and its files, with counts.
    """
    from dask.distributed import as_completed

    from .warmup import warm_up

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"output folder {out} is a file; give a folder name")
    jobs = plan_jobs(source, manifest=manifest, kind=kind, case=case, exclude=out)
    names: dict[str, Path] = {}
    for job in jobs:
        other = names.setdefault(report_path(out, job.recording).name, job.recording)
        if other != job.recording:
            raise ParameterError(f"recordings {other} and {job.recording} would share the report "
                                 f"{report_path(out, job.recording)}; diagnose them in separate batches")
    rows: dict[Path, dict] = {}
    todo = []
    code = _code()
    for job in jobs:
        try:
            sha, holdout_sha = _sha256(job.recording), _file_sha(job.holdout)
        except OSError as error:
            rows[job.recording] = _row(job, None, "failed", None, f"cannot read: {error.strerror}", 0.0, out)
            continue
        report = None if force else _reusable(report_path(out, job.recording), sha, holdout_sha, job.subject, code)
        if report is None:
            todo.append(job)
        else:
            rows[job.recording] = _row(job, sha, "reused", report, None, 0.0, out)
    reused = sum(row["status"] == "reused" for row in rows.values())
    progress = Progress(len(todo), "diagnosis", progress_stream)
    progress.say(f"{len(jobs)} recordings: {reused} reports up to date, {len(todo)} to diagnose on "
                 f"{worker_count(client)} workers")
    if todo:  # each worker imports the diagnosis before its first recording, all of them at once
        progress.say(f"workers warmed up in {warm_up(client, 'diagnosis'):.1f} s")
        progress.bar.reset(total=len(todo))  # the ETA counts from here

    pending = iter(todo)
    sent: dict = {}  # future -> (job, sha256, holdout's sha256, when sent)
    completed = as_completed()

    def send_next() -> None:
        for job in pending:
            refusal = _too_long(job)
            if refusal is not None:  # refused here, before its bytes go to a worker
                rows[job.recording] = _row(job, None, "failed", None, refusal, 0.0, out)
                progress.step(job.recording.name, "failed")
                continue
            try:
                data = job.recording.read_bytes()
                held_out = None if job.holdout is None else (job.holdout.name, job.holdout.read_bytes())
            except OSError as error:
                rows[job.recording] = _row(job, None, "failed", None, f"cannot read: {error.strerror}", 0.0, out)
                progress.step(job.recording.name, "failed")
                continue
            future = client.submit(diagnose_bytes, job.recording.name, data, kind=job.subject["kind"],
                                   case=job.case_file, holdout=held_out, shown=str(job.recording),
                                   holdout_shown=None if job.holdout is None else str(job.holdout), pure=False)
            sent[future] = (job, hashlib.sha256(data).hexdigest(),
                            None if held_out is None else hashlib.sha256(held_out[1]).hexdigest(), time.perf_counter())
            completed.add(future)
            return

    for _ in range(IN_FLIGHT_PER_WORKER * worker_count(client) + 1):
        send_next()
    try:
        with progress:
            _gather(completed, sent, send_next, rows, progress, out)
    except interrupts.Interrupted as interruption:  # the reports finished so far are kept: a rerun resumes
        interruption.outputs_written = any(row["status"] == "diagnosed" for row in rows.values())
        raise
    table = pd.DataFrame([rows[job.recording] for job in jobs], columns=list(TABLE_COLUMNS))
    files = (out / f"{TABLE}.parquet", out / f"{TABLE}.csv")
    with atomic.outputs() as staging:
        table.to_parquet(staging.file(files[0]), index=False)
        table.to_csv(staging.file(files[1]), index=False)
    counts = table["status"].value_counts()
    return BatchResult(table, files, int(counts.get("diagnosed", 0)), int(counts.get("reused", 0)),
                       int(counts.get("failed", 0)))
