"""Recordings to diagnose: read, check and clean, before any model sees them.

Formats: CSV, TDMS (LabVIEW, via npTDMS; the first group's channels are the columns) and
Parquet (via pyarrow). Columns carry their unit as a suffix:

| kind | required | alternatives / optional |
|---|---|---|
| infusion | t_s, Q_m3_s, p_Pa | |
| needle | t_s, z_m, F_N | |
| actuator | t_s, T_Nmm, and alpha or i_A | omega_rad_s, T_ref_Nmm, temp_C |
| damper | t_s, F_N, u_V or i_A, x_m or v_m_s | |

Problems that make a recording unusable raise :class:`ParameterError` (missing columns,
time not increasing, too many missing values). Problems that only make part of it
unusable are warnings, and that part is excluded and reported, never modelled: runs of
missing values, and a clipped or saturated sensor (the signal pinned at its extreme for
10 samples or more; pinned at zero counts as rest, not as clipping).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bio2haptic.io import numeric_columns, read_table, table_chunks, table_rows
from bio2haptic.kinds import KINDS, kind_named
from kernel.validation import ParameterError

SATURATION_RUN = 10  # samples pinned at the extreme before a stretch counts as saturated
MAX_MISSING_SHARE = 0.2
MIN_USABLE_ROWS = 10
# A diagnosis of 10 min at 1 kHz (600 000 rows) takes 20-30 s (docs/diagnosis.md); a longer
# recording is refused unless a window or a block average brings it under this.
MAX_ROWS = 1_000_000
CHUNK_ROWS = 250_000  # rows parsed at a time when a recording is read in part

# magnitudes beyond which a column is almost certainly in another unit
# (kinds or None for every kind, columns, test on the table, message): magnitudes that point to another
# unit or a flipped sign. Each fails the fit-quality gate (quality.fit_quality).
UNIT_HINTS = (
    (None, ("p_Pa",), lambda d: 0 < np.nanmax(np.abs(d["p_Pa"])) < 50.0,
     "p_Pa peaks below 50 Pa: is it in kPa or mmHg?"),
    (("infusion",), ("p_Pa",), lambda d: np.nanmedian(d["p_Pa"]) < -50.0,
     "p_Pa is mostly below zero (its median under -50 Pa) while the pump pushes: is its sign flipped?"),
    (None, ("z_m",), lambda d: np.nanmax(np.abs(d["z_m"])) > 1.0, "z_m exceeds 1 m: is it in mm?"),
    (("needle", "actuator"), ("F_N",), lambda d: np.nanmax(np.abs(d["F_N"])) > 1e3, "F_N exceeds 1 kN: is it in mN?"),
    (None, ("T_Nmm",), lambda d: 0 < np.nanmax(np.abs(d["T_Nmm"])) < 1.0, "T_Nmm peaks below 1 N mm: is it in N m?"),
    (None, ("Q_m3_s",), lambda d: np.nanmax(np.abs(d["Q_m3_s"])) > 1e-6, "Q_m3_s exceeds 1e-6 m^3/s: is it in uL/min?"),
    # an infusion of two days, a needle insertion of an hour: milliseconds written as seconds
    (("infusion",), ("t_s",), lambda d: np.ptp(d["t_s"]) > 2 * 86400.0, "t_s spans more than two days: is it in ms?"),
    (("needle",), ("t_s",), lambda d: np.ptp(d["t_s"]) > 3600.0, "t_s spans more than an hour: is it in ms?"),
    # MR dampers stroke centimetres at up to a few m/s on coils of a few amperes
    (("damper",), ("x_m",), lambda d: np.nanmax(np.abs(d["x_m"])) > 0.5, "x_m exceeds 0.5 m: is it in mm?"),
    (("damper",), ("v_m_s",), lambda d: np.nanmax(np.abs(d["v_m_s"])) > 10.0, "v_m_s exceeds 10 m/s: is it in mm/s?"),
    (("damper",), ("i_A",), lambda d: np.nanmax(np.abs(d["i_A"])) > 10.0, "i_A exceeds 10 A: is it in mA?"),
)
UNIT_DOUBTS = frozenset(message for *_, message in UNIT_HINTS)  # the warnings that put a recording's unit in doubt


@dataclass(frozen=True, eq=False)
class Recording:
    """A checked recording of one kind, ready for a diagnosis.

    Attributes
    ----------
    kind : str
    table : pandas.DataFrame
        The cleaned table (unit-suffixed columns; rows with missing values dropped).
    path : Path or None
        The file it was read from.
    usable : numpy.ndarray of bool
        Per row: False where a sensor was saturated.
    excluded : list of tuple
        Stretches left out: (t_start_s, t_end_s, reason).
    warnings : list of str
    block_samples : int
        Recorded samples averaged into each row (see :func:`averaged`).
    """

    kind: str
    table: pd.DataFrame  # cleaned: rows with missing values dropped
    path: Path | None
    usable: np.ndarray  # per row of ``table``: False where a sensor was saturated
    excluded: list = field(default_factory=list)  # (t_start_s, t_end_s, reason)
    warnings: list = field(default_factory=list)
    block_samples: int = 1  # > 1: each row is the mean of this many recorded samples (see averaged)

    @property
    def measured(self) -> str:
        return KINDS[self.kind].measured


def infer_kind(columns) -> str:
    """The recording kind whose columns a table has.

    Parameters
    ----------
    columns : iterable of str

    Returns
    -------
    str
        The first kind of :data:`bio2haptic.kinds.KINDS` whose required columns are present.

    Raises
    ------
    ParameterError
        When no kind fits, naming each kind's columns.
    """
    matches = [kind.name for kind in KINDS.values()
               if set(kind.required) <= set(columns) and all(set(group) & set(columns) for group in kind.alternatives)]
    if not matches:
        raise ParameterError(f"cannot tell the recording's kind from its columns {list(columns)}; expected "
                             + "; ".join(f"{kind.name}: {', '.join(kind.required)}" for kind in KINDS.values()))
    return matches[0]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the True runs of ``mask`` (end exclusive)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def _kind_columns(available, kind: str | None, where: str) -> tuple[str, list[str]]:
    """The recording's kind (given or inferred) and the columns a diagnosis of it reads."""
    kind = kind or infer_kind(available)
    required, alternatives = kind_named(kind).required, KINDS[kind].alternatives
    missing = [column for column in required if column not in available]
    missing += [" or ".join(group) for group in alternatives if not set(group) & set(available)]
    if missing:
        article = "an" if kind[0] in "aeiou" else "a"
        raise ParameterError(f"{where}: {article} {kind} recording needs column(s) {missing}; has {list(available)}")
    columns = list(required) + [c for group in alternatives for c in group if c in available]
    columns += [c for c in ("omega_rad_s", "T_ref_Nmm", "temp_C") if c in available and c not in columns]
    return kind, columns


def check_recording(table: pd.DataFrame, kind: str | None = None, path: Path | None = None, *,
                    rows: np.ndarray | None = None) -> Recording:
    """Validate and clean a recording table of the given (or inferred) kind.

    ``rows`` (one pair per row of ``table``): the file's data rows of its first and last
    sample, for the messages, when the table is part of a file or its block means.
    """
    where = str(path) if path else "recording"
    kind, columns = _kind_columns(table.columns, kind, where)
    data = pd.DataFrame(numeric_columns(table, columns, where), columns=columns)
    if data.empty:
        raise ParameterError(f"{where}: the recording has no data rows (at least {MIN_USABLE_ROWS} needed)")
    warnings, excluded = [], []
    finite = np.isfinite(data.to_numpy()).all(axis=1)
    if (~finite).mean() > MAX_MISSING_SHARE:
        raise ParameterError(f"{where}: {100 * (~finite).mean():.0f} % of the rows have missing values "
                             f"(at most {100 * MAX_MISSING_SHARE:.0f} % allowed)")
    t_all = data["t_s"].to_numpy()
    rows = np.repeat(np.arange(len(data))[:, None], 2, axis=1) if rows is None else np.asarray(rows)
    for start, end in _runs(~finite):
        lo, hi = t_all[max(start - 1, 0)], t_all[min(end, len(t_all) - 1)]
        excluded.append((float(lo), float(hi), f"{end - start} rows with missing values"))
        first, last = rows[start, 0], rows[end - 1, 1]
        warnings.append(f"{_rows_text(path, first, last)} {'has' if first == last else 'have'} missing or infinite "
                        "values: dropped")
    data, rows = data[finite].reset_index(drop=True), rows[finite]
    t = data["t_s"].to_numpy()
    if t.size < MIN_USABLE_ROWS:
        raise ParameterError(f"{where}: {t.size} usable row(s); at least {MIN_USABLE_ROWS} needed")
    steps = np.diff(t)
    if np.any(steps <= 0):
        index = int(np.argmax(steps <= 0)) + 1
        raise _not_increasing(where, path, rows[index, 0], t[index], t[index - 1])
    for kinds, needed, suspicious, message in UNIT_HINTS:
        if (kinds is None or kind in kinds) and set(needed) <= set(data) and suspicious(data):
            warnings.append(message)
    measured = data[KINDS[kind].measured].to_numpy()
    usable = np.ones(t.size, dtype=bool)
    # A run at the top is a clipped sensor; at the bottom only if it is not the zero of rest.
    extremes = [measured.max()] + ([measured.min()] if measured.min() != 0.0 else [])
    for extreme in extremes:
        for start, end in _runs(measured == extreme):
            if end - start >= SATURATION_RUN:
                usable[start:end] = False
                excluded.append((float(t[start]), float(t[end - 1]),
                                 f"{KINDS[kind].measured} pinned at {extreme:g} for {end - start} samples: saturated sensor"))
                warnings.append(f"{KINDS[kind].measured} saturated at {extreme:g} between {t[start]:g} and "
                                f"{t[end - 1]:g} s: excluded")
    if usable.sum() < MIN_USABLE_ROWS:
        raise ParameterError(f"{where}: only {int(usable.sum())} of {t.size} rows are usable: {KINDS[kind].measured} "
                             f"is constant or pinned at its extreme (a saturated sensor) for the rest; at least "
                             f"{MIN_USABLE_ROWS} usable rows are needed")
    return Recording(kind, data, path, usable, excluded, warnings)


def _rows_text(path: Path | None, first: int, last: int | None = None) -> str:
    """Data rows (counted from 0) as a reader finds them: a CSV file's lines (its header is line 1), otherwise
    the table's rows."""
    word, offset = ("line", 2) if path is not None and ".csv" in Path(path).suffixes else ("row", 0)
    if last is None or last == first:
        return f"{word} {first + offset}"
    return f"{word}s {first + offset}-{last + offset}"


def _not_increasing(where: str, path: Path | None, row: int, t_s: float, previous_s: float) -> ParameterError:
    # 10 digits: a 1 kHz recording's times past 1000 s differ in the 7th
    return ParameterError(f"{where}: t_s [s] must be strictly increasing; {_rows_text(path, row)} has {t_s:.10g} "
                          f"after {previous_s:.10g}")


def read_recording(path: str | Path, kind: str | None = None, *, window_s: tuple[float, float] | None = None,
                   decimate: int = 1) -> Recording:
    """Read and check a recording file (CSV, TDMS or Parquet).

    A recording of more than :data:`MAX_ROWS` rows is refused before its values are read,
    unless ``window_s`` or ``decimate`` bring it under; those are read piece by piece, in
    bounded memory.

    Parameters
    ----------
    path : str or Path
    kind : str, optional
        The expected kind; inferred from the columns when None.
    window_s : (float, float), optional
        Keep only the rows with start <= t_s <= end [s].
    decimate : int
        Average blocks of this many consecutive samples (a boxcar anti-aliasing filter) while
        reading; 1 keeps every sample.

    Returns
    -------
    Recording
    """
    path = Path(path)
    if isinstance(decimate, bool) or not isinstance(decimate, int) or not 1 <= decimate <= MAX_ROWS:
        raise ParameterError(f"--decimate N (samples per block) must be a whole number from 1 to {MAX_ROWS}; "
                             f"got {decimate!r}")
    if window_s is not None:
        start, end = (float(value) for value in window_s)
        if not (math.isfinite(start) and math.isfinite(end) and start < end):
            raise ParameterError(f"window START:END [s] must be two finite times with START < END; got {start:g}:{end:g}")
    rows = table_rows(path, "recording")
    if window_s is None and rows // decimate > MAX_ROWS:
        raise TooLong(_too_long(path, rows, decimate), rows)
    if window_s is None and decimate == 1:
        return check_recording(read_table(path, "recording"), kind, path)
    return _read_part(path, kind, window_s, decimate)


class TooLong(ParameterError):
    """A recording file with more rows than a diagnosis reads (``rows``), refused before its values are read."""

    def __init__(self, message: str, rows: int) -> None:
        super().__init__(message)
        self.rows = rows


def smallest_block(rows: int) -> int:
    """The smallest ``--decimate N`` that brings ``rows`` under :data:`MAX_ROWS` (rows // N <= MAX_ROWS)."""
    return rows // (MAX_ROWS + 1) + 1


def _too_long(path: Path, rows: int, decimate: int) -> str:
    needed = smallest_block(rows)
    return (f"{path}: {rows} rows{f' averaged in blocks of {decimate}' if decimate > 1 else ''} are more than a "
            f"diagnosis reads (at most {MAX_ROWS}); diagnose part of it with --window START:END [s], or average "
            f"it with --decimate N (N >= {needed}; blocks of N samples, mind the model's fastest dynamics)")


def _read_part(path: Path, kind: str | None, window_s, block: int) -> Recording:
    """The rows of ``path`` inside ``window_s``, averaged in blocks of ``block``, read piece by piece."""
    where, pieces, carry, kept, read = str(path), [], None, 0, 0
    columns, spans, carry_rows, last = None, [], np.empty(0, dtype=int), (-1, -math.inf)
    for chunk in table_chunks(path, "recording", CHUNK_ROWS):
        if columns is None:
            kind, columns = _kind_columns(chunk.columns, kind, where)
        values = numeric_columns(chunk, columns, where)
        rows = np.asarray(chunk.index, dtype=int)  # the file's data rows
        read += len(values)
        t = values[:, 0]
        timed = np.isfinite(t)  # every sample read, before a window or a block hides it
        t_read, rows_read = np.concatenate([[last[1]], t[timed]]), np.concatenate([[last[0]], rows[timed]])
        if np.any(np.diff(t_read) <= 0):
            index = int(np.argmax(np.diff(t_read) <= 0)) + 1
            raise _not_increasing(where, path, rows_read[index], t_read[index], t_read[index - 1])
        if window_s is not None:  # a row without its time belongs where the time before it does (reported below)
            t_before = pd.Series(np.concatenate([[last[1]], t])).ffill().to_numpy()[1:]
            inside = (t_before >= window_s[0]) & (t_before <= window_s[1])
            values, rows = values[inside], rows[inside]
        last = (rows_read[-1], t_read[-1])
        if carry is not None:
            values, rows = np.concatenate([carry, values]), np.concatenate([carry_rows, rows])
        whole = len(values) // block * block
        pieces.append(values[:whole].reshape(-1, block, len(columns)).mean(axis=1))
        spans.append(np.column_stack([rows[:whole:block], rows[block - 1:whole:block]]))
        carry, carry_rows = values[whole:], rows[whole:]
        kept += len(pieces[-1])
        if kept > MAX_ROWS:
            raise ParameterError(_too_long(path, kept * block, block).replace(" rows", " rows in the window", 1))
        if window_s is not None and last[1] > window_s[1]:
            break  # time increases (checked above on every row read): nothing later is inside
    if columns is None:
        raise ParameterError(f"{where}: the recording has no rows")
    table = pd.DataFrame(np.concatenate(pieces) if pieces else np.empty((0, len(columns))), columns=columns)
    samples = kept * block + len(carry)  # inside the window
    if read == 0:
        raise ParameterError(f"{where}: the recording has no data rows (at least {MIN_USABLE_ROWS} needed)")
    if window_s is not None and samples == 0:
        raise ParameterError(f"{where}: no row has {window_s[0]:g} <= t_s <= {window_s[1]:g} s")
    if samples and len(table) < MIN_USABLE_ROWS:
        inside = f" with {window_s[0]:g} <= t_s <= {window_s[1]:g} s" if window_s else ""
        raise ParameterError(f"{where}: {samples} row(s){inside} give {len(table)} block(s) of --decimate {block}; "
                             f"at least {MIN_USABLE_ROWS} needed (--decimate N <= {samples // MIN_USABLE_ROWS})"
                             if block > 1 else f"{where}: {samples} row(s){inside}; at least {MIN_USABLE_ROWS} needed")
    recording = check_recording(table, kind, path, rows=np.concatenate(spans) if spans else None)
    notes = [f"rows with {window_s[0]:g} <= t_s <= {window_s[1]:g} s only (--window)"] if window_s else []
    if block > 1:
        notes.append(f"averaged over blocks of {block} samples while reading (--decimate {block}): "
                     f"{kept * block + len(carry)} -> {kept} rows")
    return dataclasses.replace(recording, warnings=[*notes, *recording.warnings],
                               block_samples=recording.block_samples * block)


def averaged(recording: Recording, max_samples: int) -> Recording:
    """The recording as means over blocks of consecutive samples, at most ``max_samples`` rows.

    A boxcar anti-aliasing filter before decimation: a recording sampled far faster than
    the model's dynamics carries no more physics per sample, and averaging keeps its noise
    averaged too. Each row's time is its block's mean time; a block with a saturated sample
    is not usable.
    """
    rows = len(recording.table)
    block = -(-rows // max_samples)
    if block <= 1:
        return recording
    blocks = rows // block
    table = recording.table.iloc[: blocks * block]
    means = pd.DataFrame({name: table[name].to_numpy(dtype=float).reshape(blocks, block).mean(axis=1)
                          for name in table.columns})
    usable = recording.usable[: blocks * block].reshape(blocks, block).all(axis=1)
    step_ms = 1e3 * (means["t_s"].iloc[1] - means["t_s"].iloc[0])
    note = f"averaged over blocks of {block} samples ({step_ms:.3g} ms) for the diagnosis: {rows} -> {blocks} rows"
    return Recording(recording.kind, means, recording.path, usable, recording.excluded,
                     [*recording.warnings, note], block)
