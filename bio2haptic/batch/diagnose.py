"""Diagnose a folder of recordings on a Dask cluster: one JSON report each and one table.

Each recording is read on this machine, hashed (sha256) and sent to a worker as bytes,
with the case file's bytes when the subject is a case: the workers need bio2haptic, not
this machine's files. Reports are written here as the results come back, each in one
atomic step (:mod:`bio2haptic.atomic`), so a batch that is stopped keeps every report it
finished. A rerun reuses a report whose recording and subject are unchanged (same sha256
of the recording and of the case file, same ``--kind`` or ``--case``) and diagnoses the
rest; a recording that cannot be diagnosed (a bad file) is a row with its error in the
table and no report, so the next run tries it again.

Outputs in ``out``::

    reports/NAME.json      the diagnosis report (docs/diagnosis.md) with "provenance" and "batch"
    diagnoses.parquet      one row per recording (columns: TABLE_COLUMNS)
    diagnoses.csv          the same table as CSV
"""

from __future__ import annotations

import contextlib
import glob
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
from bio2haptic.kinds import KINDS
from kernel.validation import ParameterError

from ..progress import Progress
from .cluster import worker_count

RECORDING_SUFFIXES = (".csv", ".tdms", ".parquet")
REPORTS = "reports"
TABLE = "diagnoses"  # diagnoses.parquet and diagnoses.csv
UNITS = {"infusion": "Pa", "needle": "N", "actuator": "N mm", "damper": "N"}
TABLE_COLUMNS = ("file", "sha256", "status", "kind", "verdict", "mechanisms", "rmse_unit", "rmse_nominal_fit",
                 "rmse_nominal_holdout", "rmse_improved_holdout", "top_window_t_start_s", "top_window_t_end_s",
                 "top_window_phase", "top_window_regime", "top_window_share_of_error", "seconds", "report", "error")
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


def find_recordings(source: str | Path, exclude: Path | None = None) -> list[Path]:
    """The recordings a folder (its *.csv, *.tdms, *.parquet files), a glob pattern or one file names.

    Parameters
    ----------
    source : str or Path
        A folder, a pattern such as ``runs/*.csv`` or ``runs/**/*.tdms``, or a file.
    exclude : Path, optional
        A folder whose files are never recordings (the batch's own outputs).
    """
    text = str(source)
    path = Path(source)
    if path.is_dir():
        found = [item for item in path.iterdir() if item.is_file() and item.suffix.lower() in RECORDING_SUFFIXES]
    elif path.is_file():
        found = [path]
    elif glob.has_magic(text):
        found = [Path(item) for item in glob.glob(text, recursive=True) if Path(item).is_file()]
    else:
        raise ParameterError(f"recordings {text}: no such folder or file, and not a pattern")
    if exclude is not None:
        outputs = exclude.resolve()
        found = [item for item in found if not item.resolve().is_relative_to(outputs)]
    if not found:
        raise ParameterError(f"recordings {text}: no recordings found (*.csv, *.tdms or *.parquet files)")
    return sorted(found)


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


def diagnose_bytes(name: str, data: bytes, *, kind: str | None, case: tuple[str, bytes] | None,
                   shown: str | None = None) -> dict:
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
    shown : str, optional
        How an error message names the recording (default ``name``).

    Returns
    -------
    dict
        ``report`` (the report with the worker's provenance, no inputs yet) or None,
        ``error`` (one line) or None, ``seconds`` [s].
    """
    from bio2haptic.diagnose.report import report_dict, run_diagnosis
    from bio2haptic.tissue import case_parameters
    from bio2haptic.provenance import provenance

    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bio2haptic-batch-") as folder:
        recording = Path(folder) / name
        recording.write_bytes(data)
        case_path = None
        if case is not None:
            case_path = Path(folder) / "case" / case[0]
            case_path.parent.mkdir()
            case_path.write_bytes(case[1])
        try:
            with contextlib.redirect_stderr(text_io.StringIO()):
                d = run_diagnosis(recording, case=case_path, kind=kind)
                parameters = case_parameters(load_case(case_path)) if case_path is not None else None
        except Exception as error:  # one recording's failure is a row of the table, never the end of the batch
            message = _one_line(error).replace(str(recording), shown or name)
            if case_path is not None:
                message = message.replace(str(case_path), case[0])
            return {"report": None, "error": message, "seconds": time.perf_counter() - started}
    return {"report": report_dict(d, provenance(inputs={}, parameters=parameters, seed=None)), "error": None,
            "seconds": time.perf_counter() - started}


def check_subject(kind: str | None, case: str | None):
    """(batch record, case file's name and bytes or None) after checking the subject here, before any work."""
    from bio2haptic.diagnose.report import subject_from_case

    if (kind is None) == (case is None):
        raise ParameterError("give --kind infusion|needle|actuator|damper or --case CASE (one of them)")
    if kind is not None:
        if kind not in KINDS:
            raise ParameterError(f"--kind must be one of {', '.join(KINDS)}, got {kind!r}")
        return {"kind": kind, "case": None, "case_sha256": None}, None
    subject_from_case(case)  # refuses a procedure case or a bad file now, not once per recording
    loaded = load_case(case)
    data = Path(loaded.path).read_bytes()
    return ({"kind": None, "case": case, "case_file": str(loaded.path),
             "case_sha256": hashlib.sha256(data).hexdigest()}, (Path(loaded.path).name, data))


def _reusable(path: Path, sha: str, subject: dict) -> dict | None:
    """The report at ``path`` if it diagnosed a recording with this sha256 and the same subject."""
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
        recorded = report["provenance"]["inputs"]["recording"]["sha256"]
        batch = report["batch"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    same = recorded == sha and all(batch.get(key) == subject[key] for key in ("kind", "case", "case_sha256"))
    return report if same else None


def _row(recording: Path, sha: str | None, status: str, report: dict | None, error: str | None,
         seconds: float, out: Path) -> dict:
    nan = math.nan
    row = dict.fromkeys(TABLE_COLUMNS)
    row.update(file=str(recording), sha256=sha, status=status, error=error, seconds=round(seconds, 3),
               rmse_nominal_fit=nan, rmse_nominal_holdout=nan, rmse_improved_holdout=nan,
               top_window_t_start_s=nan, top_window_t_end_s=nan, top_window_share_of_error=nan)
    if report is None:
        return row
    improved = report.get("improved")
    windows = report.get("mismatch") or []
    top = max(windows, key=lambda window: window["share_of_error"]) if windows else None
    row.update(kind=report["kind"], verdict=report["verdict"],
               mechanisms="+".join(improved["mechanisms"]) if improved else "", rmse_unit=UNITS[report["kind"]],
               rmse_nominal_fit=report["baseline"]["rmse_fit"], rmse_nominal_holdout=report["baseline"]["rmse_holdout"],
               rmse_improved_holdout=improved["rmse_holdout"] if improved else nan,
               seconds=report.get("seconds", seconds), report=str(report_path(out, recording)))
    if top is not None:
        row.update(top_window_t_start_s=top["t_start_s"], top_window_t_end_s=top["t_end_s"],
                   top_window_phase=top["phase"], top_window_regime=top["regime"],
                   top_window_share_of_error=top["share_of_error"])
    return row


def _write_report(path: Path, report: dict) -> None:
    with atomic.outputs() as staging:
        staging.file(path).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")


def _gather(completed, sent: dict, send_next, rows: dict, progress: Progress, subject: dict, out: Path) -> None:
    """Write each report as its diagnosis returns, and send the next recording."""
    for future in completed:
        recording, sha, when = sent.pop(future)
        try:
            outcome = future.result()
        except Exception as error:  # the worker died or could not run the task
            outcome = {"report": None, "error": f"worker failed: {_one_line(error)}",
                       "seconds": time.perf_counter() - when}
        finally:
            future.release()
        send_next()
        report = outcome["report"]
        if report is None:
            rows[recording] = _row(recording, sha, "failed", None, outcome["error"], outcome["seconds"], out)
            progress.step(recording.name, "failed")
            continue
        report["provenance"]["inputs"] = {"recording": {"path": str(recording), "sha256": sha}}
        if subject["case"] is not None:
            report["provenance"]["inputs"]["case"] = {"path": subject["case_file"], "sha256": subject["case_sha256"]}
        report["batch"] = {"recording": str(recording), **subject}
        _write_report(report_path(out, recording), report)
        rows[recording] = _row(recording, sha, "diagnosed", report, None, outcome["seconds"], out)
        progress.step(recording.name, "diagnosed")


def diagnose_batch(source, out: str | Path, *, client, kind: str | None = None, case: str | None = None,
                   force: bool = False, progress_stream=None) -> BatchResult:
    """Diagnose every recording of ``source`` on the Dask ``client``'s cluster.

    Parameters
    ----------
    source : str or Path
        A folder, a glob pattern or a file (see :func:`find_recordings`).
    out : str or Path
        The batch's folder: ``reports/``, ``diagnoses.parquet``, ``diagnoses.csv``.
    client : dask.distributed.Client
        Where the diagnoses run (see :func:`bio2haptic.batch.cluster.dask_client`).
    kind, case : str, optional
        The subject, as ``bio2haptic diagnose --kind`` or ``--case`` (one of them).
    force : bool
        Diagnose every recording again, even one whose report is up to date.
    progress_stream : file, optional
        Where the progress goes (default stderr; shown only on a terminal, see bio2haptic.progress).

    Returns
    -------
    BatchResult
        The table (one row per recording, in file order) and its files, with counts.
    """
    from dask.distributed import as_completed

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"output folder {out} is a file; give a folder name")
    subject, case_file = check_subject(kind, case)
    recordings = find_recordings(source, exclude=out)
    names: dict[str, Path] = {}
    for recording in recordings:
        other = names.setdefault(report_path(out, recording).name, recording)
        if other != recording:
            raise ParameterError(f"recordings {other} and {recording} would share the report "
                                 f"{report_path(out, recording)}; diagnose them in separate batches")
    rows: dict[Path, dict] = {}
    todo = []
    for recording in recordings:
        try:
            sha = _sha256(recording)
        except OSError as error:
            rows[recording] = _row(recording, None, "failed", None, f"cannot read: {error.strerror}", 0.0, out)
            continue
        report = None if force else _reusable(report_path(out, recording), sha, subject)
        if report is None:
            todo.append(recording)
        else:
            rows[recording] = _row(recording, sha, "reused", report, None, 0.0, out)
    progress = Progress(len(todo), "diagnosis", progress_stream)
    reused = sum(row["status"] == "reused" for row in rows.values())
    progress.say(f"{len(recordings)} recordings: {reused} reports up to date, {len(todo)} to diagnose on "
                 f"{worker_count(client)} workers")

    pending = iter(todo)
    sent: dict = {}  # future -> (recording, sha256, when sent)
    completed = as_completed()

    def send_next() -> None:
        for recording in pending:
            try:
                data = recording.read_bytes()
            except OSError as error:
                rows[recording] = _row(recording, None, "failed", None, f"cannot read: {error.strerror}", 0.0, out)
                progress.step(recording.name, "failed")
                continue
            future = client.submit(diagnose_bytes, recording.name, data, kind=kind, case=case_file,
                                   shown=str(recording), pure=False)
            sent[future] = (recording, hashlib.sha256(data).hexdigest(), time.perf_counter())
            completed.add(future)
            return

    for _ in range(IN_FLIGHT_PER_WORKER * worker_count(client) + 1):
        send_next()
    try:
        with progress:
            _gather(completed, sent, send_next, rows, progress, subject, out)
    except interrupts.Interrupted as interruption:  # the reports finished so far are kept: a rerun resumes
        interruption.outputs_written = any(row["status"] == "diagnosed" for row in rows.values())
        raise
    table = pd.DataFrame([rows[recording] for recording in recordings], columns=list(TABLE_COLUMNS))
    files = (out / f"{TABLE}.parquet", out / f"{TABLE}.csv")
    with atomic.outputs() as staging:
        table.to_parquet(staging.file(files[0]), index=False)
        table.to_csv(staging.file(files[1]), index=False)
    counts = table["status"].value_counts()
    return BatchResult(table, files, int(counts.get("diagnosed", 0)), int(counts.get("reused", 0)),
                       int(counts.get("failed", 0)))
