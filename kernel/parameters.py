"""Parameter sets as TOML files, loaded into frozen dataclasses.

A parameter file has three tables::

    [meta]        name, title, source, doi, notes   (all required)
    [parameters]  unit-suffixed values, exactly the fields of the dataclass
    [sources]     one source string for every key of [parameters]

Unknown or missing keys are errors, so a typo never falls back to a default.
Each package ships its built-in sets in a folder, a :class:`ParameterLibrary`, where they
are found by name (``tissue_models/parameters/NAME.toml``, the actuator's, the controller's).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Generic, TypeVar

from .validation import ParameterError, read_text

META_KEYS = ("name", "title", "source", "doi", "notes")

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class ParameterMeta:
    """Provenance of a parameter set."""

    name: str
    title: str
    source: str
    doi: str
    notes: str


@dataclasses.dataclass(frozen=True)
class ParameterSet(Generic[T]):
    """Validated values, their provenance and a source for every value."""

    values: T
    meta: ParameterMeta
    sources: dict[str, str]


def check_keys(where: str, found: set[str], expected: set[str]) -> None:
    """Refuse a table whose keys are not exactly ``expected``.

    Parameters
    ----------
    where : str
        The file and table named in the message, e.g. ``"brain.toml [meta]"``.
    found, expected : set of str
        The keys the table has and the keys it must have.

    Raises
    ------
    ParameterError
        One line naming the unknown and the missing keys and the expected set.
    """
    unknown = sorted(found - expected)
    missing = sorted(expected - found)
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown keys {unknown}")
        if missing:
            parts.append(f"missing keys {missing}")
        raise ParameterError(f"{where}: {'; '.join(parts)}; expected exactly {sorted(expected)}")


def table(data: dict, key: str, where: str) -> dict:
    """``data[key]``, which must be a TOML table."""
    value = data[key]
    if not isinstance(value, dict):
        raise ParameterError(f"{where}: [{key}] must be a table, got {value!r}")
    return value


def parse_meta(data: dict, where: str) -> ParameterMeta:
    """The ``[meta]`` table of a parameter file (name, description, source), every key required.

    Parameters
    ----------
    data : dict
        The parsed TOML document.
    where : str
        The file, for the messages.

    Returns
    -------
    ParameterMeta
    """
    meta = table(data, "meta", where)
    check_keys(f"{where} [meta]", set(meta), set(META_KEYS))
    return ParameterMeta(**{key: str(meta[key]) for key in META_KEYS})


def parse_values(values: dict, sources: dict, fields: set[str], where: str) -> tuple[dict, dict[str, str]]:
    """Values and their sources, each with exactly ``fields`` as keys (``where`` names the table)."""
    check_keys(where, set(values), fields)
    check_keys(f"{where} sources", set(sources), fields)
    return values, {key: str(text) for key, text in sources.items()}


def parse_parameter_table(data: dict, cls: type[T], where: str) -> ParameterSet[T]:
    """Build a :class:`ParameterSet` from an already parsed TOML document."""
    check_keys(where, set(data), {"meta", "parameters", "sources"})
    fields = {field.name for field in dataclasses.fields(cls)}
    values, sources = parse_values(table(data, "parameters", where), table(data, "sources", where), fields,
                                   f"{where} [parameters]")
    return ParameterSet(values=cls(**values), meta=parse_meta(data, where), sources=sources)


def read_toml_file(path: Path) -> tuple[dict, str]:
    """Parsed TOML of a file, and where it came from (for messages)."""
    try:
        return tomllib.loads(read_text(path, "a parameter set (TOML)")), str(path)
    except FileNotFoundError:
        raise ParameterError(f"parameter file not found: {path}") from None
    except tomllib.TOMLDecodeError as error:
        raise ParameterError(f"{path}: not valid TOML ({error})") from None


def load_parameter_file(path: str | Path, cls: type[T]) -> ParameterSet[T]:
    """Load one parameter file into ``cls``."""
    data, where = read_toml_file(Path(path))
    return parse_parameter_table(data, cls, where)


@dataclasses.dataclass(frozen=True)
class ParameterLibrary:
    """A folder of built-in parameter sets, found by name; a ``.toml`` path is taken as it is.

    ``what`` names the sets in messages ("parameter set", "actuator parameter set").
    """

    folder: Path
    what: str = "parameter set"

    def names(self) -> list[str]:
        """Names of the built-in sets."""
        return sorted(path.stem for path in self.folder.glob("*.toml"))

    def resolve(self, name_or_path: str | Path) -> Path:
        """Path of a built-in set given its name, or the given path itself."""
        path = Path(name_or_path)
        if path.suffix == ".toml":
            return path
        candidate = self.folder / f"{name_or_path}.toml"
        if not candidate.exists():
            raise ParameterError(f"unknown {self.what} {str(name_or_path)!r}; built-in sets: {', '.join(self.names())}")
        return candidate

    def read_toml(self, name_or_path: str | Path) -> tuple[dict, str]:
        """Parsed TOML of a built-in set or file, and where it came from."""
        return read_toml_file(self.resolve(name_or_path))

    def load(self, name_or_path: str | Path, cls: type[T]) -> ParameterSet[T]:
        """Load a set by built-in name or file path into ``cls`` (``[meta]``, ``[parameters]``, ``[sources]``)."""
        return load_parameter_file(self.resolve(name_or_path), cls)
