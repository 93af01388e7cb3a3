"""Input checks that fail with a message a person can act on.

Every check raises :class:`ParameterError` (a ``ValueError``) naming the quantity,
its unit, the value received and the accepted range.
"""

from __future__ import annotations

import codecs
import dataclasses
import difflib
import math

import numpy as np


class ParameterError(ValueError):
    """A physical input is missing, malformed or outside its accepted range."""


def read_text(path, what: str) -> str:
    """The UTF-8 text of a file, or a :class:`ParameterError` naming the file if it is not text.

    Parameters
    ----------
    path : str or Path
        The file to read. A missing file raises ``FileNotFoundError`` as usual.
    what : str
        What the file should hold, for the message ("a case (TOML)", ...).
    """
    scan_text(path, what)
    with open(path, encoding="utf-8", newline="") as handle:  # newline="": the text as it is in the file
        return handle.read()


TEXT_CHUNK_BYTES = 1 << 23  # 8 MiB: scanning a 240 MB recording holds no more than this


def scan_text(path, what: str) -> int:
    """Check, chunk by chunk, that a file is UTF-8 text without NUL bytes; its number of lines.

    :func:`read_text`'s checks, without holding the file in memory (a 5-million-row CSV
    recording is some 240 MB of text); offsets are in bytes.
    """
    decoder = codecs.getincrementaldecoder("utf-8")()
    offset, lines, last = 0, 0, b"\n"
    with open(path, "rb") as handle:
        while chunk := handle.read(TEXT_CHUNK_BYTES):
            pending = decoder.getstate()[0]  # bytes of a character split across chunks
            try:
                decoder.decode(chunk)
            except UnicodeDecodeError as error:
                data = pending + chunk
                raise ParameterError(f"{path}: not a text file (byte 0x{data[error.start]:02x} at offset "
                                     f"{offset - len(pending) + error.start} is not UTF-8); expected {what} as "
                                     "UTF-8 text") from None
            nul = chunk.find(b"\0")
            if nul >= 0:
                raise ParameterError(f"{path}: not a text file (NUL byte at offset {offset + nul}); expected {what} "
                                     "as UTF-8 text")
            # a lone CR ends a line too (old Mac files, which pandas reads): such a file was one line
            lines += chunk.count(b"\n") + chunk.count(b"\r") - chunk.count(b"\r\n")
            lines -= last == b"\r" and chunk[:1] == b"\n"  # a CRLF split across chunks: one line end
            offset, last = offset + len(chunk), chunk[-1:]
    try:
        decoder.decode(b"", final=True)
    except UnicodeDecodeError:
        raise ParameterError(f"{path}: not a text file (it ends inside a UTF-8 character); expected {what} as "
                             "UTF-8 text") from None
    return lines + (last not in (b"\n", b"\r"))


def _describe(value) -> str:
    return f"{value:.6g}" if isinstance(value, (int, float)) else repr(value)


def check_finite(name: str, value, unit: str) -> float:
    """Return ``value`` as float if it is a finite real number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} [{unit}] must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ParameterError(f"{name} [{unit}] must be finite, got {_describe(number)}")
    return number


def check_range(
    name: str,
    value,
    unit: str,
    low: float,
    high: float,
    *,
    low_inclusive: bool = False,
    high_inclusive: bool = True,
) -> float:
    """Return ``value`` if it lies in the interval from ``low`` to ``high``."""
    number = check_finite(name, value, unit)
    above = number >= low if low_inclusive else number > low
    below = number <= high if high_inclusive else number < high
    if not (above and below):
        left = "[" if low_inclusive else "("
        right = "]" if high_inclusive else ")"
        raise ParameterError(
            f"{name} [{unit}] = {_describe(number)} is outside the accepted range "
            f"{left}{low:.6g}, {high:.6g}{right}"
        )
    return number


def check_positive(name: str, value, unit: str, high: float = math.inf) -> float:
    """Return ``value`` if it is finite and strictly positive (and at most ``high``)."""
    return check_range(name, value, unit, 0.0, high)


def check_increasing(name: str, values, unit: str, *, strict: bool = True) -> np.ndarray:
    """Return ``values`` as a float array if finite and (strictly) increasing."""
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size < 2:
        raise ParameterError(f"{name} [{unit}] must be a 1-D series of at least 2 values")
    bad = ~np.isfinite(array)
    if bad.any():
        index = int(np.argmax(bad))
        raise ParameterError(f"{name} [{unit}] must be finite, got {array[index]} at index {index}")
    steps = np.diff(array)
    wrong = steps <= 0 if strict else steps < 0
    if wrong.any():
        index = int(np.argmax(wrong)) + 1
        order = "strictly increasing" if strict else "non-decreasing"
        raise ParameterError(
            f"{name} [{unit}] must be {order}: value {array[index]:.6g} at index {index} "
            f"follows {array[index - 1]:.6g}"
        )
    return array


def check_known_keys(where: str, keys, allowed) -> None:
    """Refuse the first key not in ``allowed``, naming the closest allowed one (a typo is the usual cause)."""
    for key in keys:
        if key not in allowed:
            near = difflib.get_close_matches(str(key), sorted(allowed), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else f"; allowed: {sorted(allowed)}"
            raise ParameterError(f"{where}: unknown key {key!r}{hint}")


def check_mechanisms(given, known: tuple[str, ...], model: str) -> frozenset:
    """The named mechanisms as a frozenset; each must be one of ``known``."""
    if isinstance(given, str):
        raise ParameterError(f"{model} mechanisms must be a collection of names, got the string {given!r}")
    names = frozenset(given)
    unknown = sorted(names - set(known))
    if unknown:
        raise ParameterError(f"unknown {model} mechanism(s) {unknown}; known: {list(known)}")
    return names


def store_floats(instance, names) -> None:
    """Replace the named fields of a frozen dataclass by checked floats.

    TOML integers become floats; strings, booleans and tables are errors naming the field.
    """
    for name in names:
        value = getattr(instance, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{name} must be a number, got {value!r}")
        object.__setattr__(instance, name, float(value))  # range checks follow and catch NaN/inf


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The accepted range of a parameter field, declared once in the field's metadata."""

    quantity: str  # the name messages use ("permeability kappa")
    unit: str
    low: float
    high: float
    low_inclusive: bool = False
    high_inclusive: bool = True
    hint: str = ""  # appended to the message: the likely unit mistake

    def interval(self) -> str:
        """The accepted range as an interval: "[1e-21, 1e-15]", "(10, 1e+06]"."""
        return (f"{'[' if self.low_inclusive else '('}{self.low:g}, {self.high:g}"
                f"{']' if self.high_inclusive else ')'}")

    def check(self, value) -> float:
        try:
            return check_range(self.quantity, value, self.unit, self.low, self.high,
                               low_inclusive=self.low_inclusive, high_inclusive=self.high_inclusive)
        except ParameterError as error:
            raise ParameterError(f"{error} ({self.hint})" if self.hint else str(error)) from None


def bounded(quantity: str, unit: str, low: float, high: float, *, low_inclusive: bool = False,
            high_inclusive: bool = True, hint: str = ""):
    """A dataclass field whose accepted range is :class:`Bounds` (checked by :func:`check_bounds`)."""
    return dataclasses.field(metadata={"bounds": Bounds(quantity, unit, low, high, low_inclusive, high_inclusive,
                                                        hint)})


def bounds_of(cls_or_instance) -> dict[str, Bounds]:
    """Field name → declared :class:`Bounds` of a dataclass."""
    return {f.name: f.metadata["bounds"] for f in dataclasses.fields(cls_or_instance) if "bounds" in f.metadata}


def check_bounds(instance) -> None:
    """Check every field of ``instance`` that declares its :class:`Bounds`, in declaration order."""
    for name, bounds in bounds_of(instance).items():
        bounds.check(getattr(instance, name))
