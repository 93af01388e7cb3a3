"""What a diagnose-batch run diagnoses: recordings from a folder, a glob or a manifest, each with its subject.

A folder or a glob gives recordings that share the command's ``--kind`` or ``--case``. A
manifest is a CSV file with one row per recording::

    recording,holdout,kind,case
    runs/a.csv,runs/a_ramp.csv,damper,
    runs/b.parquet,,,infusion_medium

``recording`` is required; ``holdout`` (a second recording of the same subject with another
input, to score the candidates on, as ``bio2haptic diagnose --holdout``), ``kind`` and
``case`` may be empty. A row without ``kind`` and ``case`` takes the command's. Relative
paths are relative to the manifest's folder.
"""

from __future__ import annotations

import csv
import glob
import hashlib
from dataclasses import dataclass
from pathlib import Path

from bio2haptic.cases import load_case
from bio2haptic.kinds import KINDS
from kernel.validation import ParameterError

RECORDING_SUFFIXES = (".csv", ".tdms", ".parquet")
MANIFEST_COLUMNS = ("recording", "holdout", "kind", "case")


@dataclass(frozen=True)
class Job:
    """One recording to diagnose: its file, its held-out recording, its subject."""

    recording: Path
    holdout: Path | None
    subject: dict  # the report's "batch" record: kind, case, case_file, case_sha256
    case_file: tuple[str, bytes] | None  # the case file's name and bytes, sent with the task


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


def _manifest_rows(manifest: Path) -> list[dict]:
    try:
        with open(manifest, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            columns = [name.strip() for name in reader.fieldnames or []]
            rows = [{key.strip(): (value or "").strip() for key, value in row.items() if key is not None}
                    for row in reader]
    except OSError as error:
        raise ParameterError(f"manifest {manifest}: {error.strerror or error}") from None
    except (UnicodeDecodeError, csv.Error) as error:
        raise ParameterError(f"manifest {manifest}: not a CSV text file ({error})") from None
    unknown = [name for name in columns if name not in MANIFEST_COLUMNS]
    if "recording" not in columns or unknown:
        what = f"unknown column(s) {unknown}" if unknown else "no 'recording' column"
        raise ParameterError(f"manifest {manifest}: {what}; its columns are {', '.join(MANIFEST_COLUMNS)} "
                             "(recording required)")
    if not rows:
        raise ParameterError(f"manifest {manifest}: no rows")
    return rows


def read_manifest(manifest: str | Path, kind: str | None = None, case: str | None = None) -> list[Job]:
    """The jobs of a manifest CSV (see the module's docstring); ``kind``/``case`` serve rows that name neither.

    Every file, kind and case is checked here, so a bad row stops the batch before any work.
    """
    manifest = Path(manifest)
    folder = manifest.parent
    subjects: dict = {}  # (kind, case) -> check_subject's answer, a case file read once
    jobs = []
    for number, row in enumerate(_manifest_rows(manifest), start=2):  # line 1 is the header
        where = f"manifest {manifest} line {number}"
        row_kind, row_case = row.get("kind") or None, row.get("case") or None
        if row_kind and row_case:
            raise ParameterError(f"{where}: give kind or case, not both")
        if row_case and not Path(row_case).is_absolute() and (folder / row_case).is_file():
            row_case = str(folder / row_case)  # a case file next to the manifest; otherwise a library name
        pair = (row_kind, row_case) if (row_kind or row_case) else (kind, case)
        if pair not in subjects:
            try:
                subjects[pair] = check_subject(*pair)
            except ParameterError as error:
                raise ParameterError(f"{where}: {error}") from None
        paths = {}
        for column in ("recording", "holdout"):
            text = row.get(column) or ""
            if not text:
                continue
            path = Path(text) if Path(text).is_absolute() else folder / text
            if not path.is_file():
                raise ParameterError(f"{where}: {column} {path}: no such file")
            paths[column] = path
        if "recording" not in paths:
            raise ParameterError(f"{where}: the recording column is empty")
        jobs.append(Job(paths["recording"], paths.get("holdout"), *subjects[pair]))
    return jobs


def plan_jobs(source, *, manifest=None, kind: str | None = None, case: str | None = None,
              exclude: Path | None = None) -> list[Job]:
    """The jobs of a folder, glob or file (``source``, one subject) or of a ``manifest``, in file order."""
    if (source is None) == (manifest is None):
        raise ParameterError("give a folder, glob or file of recordings, or --manifest FILE.csv (one of them)")
    if manifest is not None:
        return read_manifest(manifest, kind, case)
    subject, case_file = check_subject(kind, case)
    return [Job(recording, None, subject, case_file) for recording in find_recordings(source, exclude)]
