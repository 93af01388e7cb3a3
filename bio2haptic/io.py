"""Files in and out: CSV tables, and the refusal to overwrite.

All-or-nothing writes of several files are :mod:`bio2haptic.atomic`.
"""

from __future__ import annotations

from pathlib import Path

import io as _text_io

import numpy as np
import pandas as pd

from kernel.validation import ParameterError, read_text


def read_csv(path: str | Path, what: str) -> pd.DataFrame:
    """A CSV table, or a one-line :class:`ParameterError` naming the file.

    Parameters
    ----------
    path : str or Path
        The CSV file. A missing file raises ``FileNotFoundError`` as usual.
    what : str
        What the file should be, for the message ("duty sweep recording", ...).
    """
    text = read_text(path, f"a {what} (CSV)")
    try:
        return pd.read_csv(_text_io.StringIO(text))
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        reason = " ".join(str(error).split())  # pandas' messages span lines
        raise ParameterError(f"{path}: not a readable CSV {what} ({reason})") from None


def read_table(path: str | Path, what: str) -> pd.DataFrame:
    """A recorded table from CSV, TDMS (LabVIEW: the first group's channels are the columns) or Parquet.

    Every command that reads a recording reads it here; ``what`` names it in messages.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            return read_csv(path, what)
        if suffix == ".tdms":
            from nptdms import TdmsFile

            groups = TdmsFile.read(path).groups()
            if not groups:
                raise ParameterError(f"{path}: the TDMS file has no groups")
            return pd.DataFrame({channel.name: channel[:] for channel in groups[0].channels()})
        if suffix in (".parquet", ".pq"):
            return pd.read_parquet(path)
    except FileNotFoundError:
        raise ParameterError(f"recording not found: {path}") from None
    except ParameterError:
        raise
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as error:
        raise ParameterError(f"{path}: not a readable {suffix[1:]} file ({error})") from None
    raise ParameterError(f"{path}: a {what} must be .csv, .tdms or .parquet")


def numeric_columns(table: pd.DataFrame, columns, where: str) -> np.ndarray:
    """The ``columns`` of ``table`` as a float array (one column each), or an error naming column and line.

    Parameters
    ----------
    table : pandas.DataFrame
        A table read from a CSV file with a header line.
    columns : sequence of str
        Columns that must hold numbers (empty cells are NaN, not an error).
    where : str
        The file, for the message.
    """
    result = np.empty((len(table), len(columns)))
    for index, name in enumerate(columns):
        raw = table[name]
        values = pd.to_numeric(raw, errors="coerce")
        bad = values.isna() & raw.notna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise ParameterError(f"{where}: column {name}, line {row + 2}: {raw.iloc[row]!r} is not a number")
        result[:, index] = values.to_numpy(dtype=float)
    return result


def refuse_overwrite(paths, force: bool) -> None:
    """Raise unless ``force`` if any of ``paths`` exists already."""
    existing = [Path(path) for path in paths if Path(path).exists()]
    if existing and not force:
        raise ParameterError(f"{existing[0]} exists; choose another output or pass --force to overwrite")


def write_csv(path: Path, table, digits: int = 7) -> None:
    """A table as CSV: numbers with ``digits`` significant digits, other columns as text.

    Several times faster than ``DataFrame.to_csv`` with a float format, which matters for
    1 kHz recordings of long procedures. Text must not contain commas.
    """
    numeric = [table[name].to_numpy().dtype.kind in "fiub" for name in table.columns]
    if all(numeric):
        np.savetxt(path, table.to_numpy(dtype=float), fmt=f"%.{digits}g", delimiter=",",
                   header=",".join(table.columns), comments="")
        return
    columns = [np.char.mod(f"%.{digits}g", table[name].to_numpy(dtype=float)) if is_number
               else table[name].to_numpy().astype(str) for name, is_number in zip(table.columns, numeric)]
    lines = [",".join(table.columns), *(",".join(row) for row in zip(*columns))]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
