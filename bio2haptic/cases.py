"""Case files of the clinical-demo library: load, validate, list.

A case is one TOML file (``cases/NAME.toml``)::

    [case]      title, context, sources (list), family (optional: the name of the family the
                case belongs to, e.g. "paper_infusion"; see :func:`families`)
    [model]     kind = "infusion" | "needle" | "procedure"; parameter sets; mechanisms;
                [model.overrides] of single parameter values
    [schedule]  infusion: program = [[duration_s, Q_start_m3_s, Q_end_m3_s], ...]
    [motion]    needle: arguments of NeedleMotion.standard (depth_m, speed_m_s, hold_s, ...)
    [scaling]   mode, gain, range = [low, high] of the signal [Pa or N] (see bio2haptic.reference)
    [render]    controller = "hhc" | "ffpi" | "pid", playback_s (optional)
    [interactive]  optional: mode = "needle" (needle cases: lead_mm_per_turn 2-10, z0_m the
                needle depth at knob angle 0) or "syringe" (infusion cases: lead_mm_per_turn
                0.1-5 of plunger travel, syringe = a bore name or syringe_bore_mm); see
                docs/interactive.md

A ``procedure`` has both: the needle goes in, holds while the pump program runs, and
comes out; the pressure is rendered on top of the needle force during the hold.
Unknown keys are errors that name the nearest known key.

Names are looked up in ``./cases`` first (a user's own cases), then in the library. An
installed copy reads the library as package data (``bio2haptic.case_library``, which the
wheel maps onto the repository's top-level ``cases/`` folder) through
:mod:`importlib.resources`; a checkout reads that folder directly.
"""

from __future__ import annotations

import difflib
import importlib.resources
import re
import tomllib
from dataclasses import dataclass, field
from importlib.resources.abc import Traversable
from pathlib import Path

from kernel.validation import ParameterError, check_known_keys, read_text

from .control.registry import CONTROLLER_NAMES as CONTROLLERS

KINDS = ("infusion", "needle", "procedure")
SECTIONS = {
    "case": {"title", "context", "sources", "family"},
    "model": {"kind", "infusion_parameters", "needle_parameters", "mechanisms", "needle_mechanisms", "overrides"},
    "schedule": {"program"},
    "motion": {"depth_m", "speed_m_s", "hold_s", "retraction_speed_m_s", "start_m", "acceleration_m_s2", "rest_s"},
    "scaling": {"mode", "gain", "force_gain", "range"},
    "render": {"controller", "playback_s"},
    "interactive": {"mode", "lead_mm_per_turn", "z0_m", "syringe", "syringe_bore_mm"},
}
INTERACTIVE_MODES = {"needle": "needle", "syringe": "infusion"}  # mode -> the case kind it drives
INTERACTIVE_KEYS = {"needle": ({"mode", "lead_mm_per_turn", "z0_m"}, {"mode", "lead_mm_per_turn", "z0_m"}),
                    "syringe": ({"mode", "lead_mm_per_turn"},
                                {"mode", "lead_mm_per_turn", "syringe", "syringe_bore_mm"})}
# A lead screw turned by the fingers: 2-10 mm of needle travel per turn; a syringe driver's plunger
# screw 0.1-5 mm per turn (docs/interactive.md).
LEAD_RANGE_MM_PER_TURN = {"needle": (2.0, 10.0), "syringe": (0.1, 5.0)}
FAMILY_NAME = re.compile(r"[a-z][a-z0-9_]*")  # part of file and folder names
LIBRARY_PACKAGE = "bio2haptic.case_library"
SOURCE_DIR = Path(__file__).resolve().parents[1] / "cases"  # the library in a checkout


@dataclass(frozen=True)
class Case:
    """A clinical-demo case: the tissue model, its inputs, the scaling to torque and the controller.

    Read from a TOML file of the case library by :func:`load_case` (docs/rendering.md lists
    the keys). Parameter values are SI; ``program`` steps are (duration [s], flow at start
    [m³/s], flow at end [m³/s]); ``motion`` holds the needle's depth program [m, s].

    Attributes
    ----------
    name, title, context : str
        Identifier, one-line title and the clinical situation in words.
    sources : tuple of str
        Where the values come from.
    kind : str
        ``infusion``, ``needle`` or ``procedure`` (both signals in one rendering).
    infusion_parameters, needle_parameters : str
        Parameter-set names or files of the tissue models.
    mechanisms, needle_mechanisms : tuple of str or None
        Optional mechanisms switched on (None: the model's defaults).
    overrides : dict
        Parameter values replacing the set's, by name (SI units in the names).
    scaling : dict
        The mapping from tissue signal to torque (``mode``, ``gain``, ``range``).
    controller : str
        The controller on the knob (default ``hhc``).
    family : str or None
        The family the case file declares it belongs to (``[case] family``), or None.
    """

    name: str
    title: str
    context: str
    sources: tuple[str, ...]
    kind: str
    infusion_parameters: str = "brain_white_matter"
    needle_parameters: str = "needle_brain"
    mechanisms: tuple[str, ...] | None = None
    needle_mechanisms: tuple[str, ...] | None = None
    overrides: dict = field(default_factory=dict)
    program: tuple[tuple[float, float, float], ...] = ()
    motion: dict = field(default_factory=dict)
    scaling: dict = field(default_factory=dict)
    controller: str = "hhc"
    playback_s: float | None = None
    interactive: dict | None = None  # the [interactive] table, checked (see _interactive)
    path: Path | None = None  # the case file (an installed library's files are file-system paths too)
    family: str | None = None

    def one_line(self) -> str:
        return f"{self.name:<28} {self.kind:<10} {self.title}"


def library() -> Traversable | None:
    """The clinical-demo case library, or None when neither copy of it is there.

    Returns
    -------
    importlib.resources.abc.Traversable or None
        The package data ``bio2haptic.case_library`` of an installed copy, else the
        ``cases/`` folder beside the package in a checkout.
    """
    try:
        return importlib.resources.files(LIBRARY_PACKAGE)
    except ModuleNotFoundError:
        return SOURCE_DIR if SOURCE_DIR.is_dir() else None


def case_directories() -> list[Traversable]:
    """Where case names are looked up, in order: ./cases, then the library."""
    folders: list[Traversable] = [Path.cwd() / "cases"] if (Path.cwd() / "cases").is_dir() else []
    found = library()
    return folders + ([found] if found is not None else [])


def case_files() -> dict[str, Traversable]:
    """Case name -> file, the first folder of :func:`case_directories` winning."""
    files: dict[str, Traversable] = {}
    for folder in case_directories():
        for item in sorted(folder.iterdir(), key=lambda entry: entry.name):
            if item.name.endswith(".toml") and item.is_file():
                files.setdefault(item.name.removesuffix(".toml"), item)
    return files


def case_names() -> list[str]:
    """Names of every case found (see :func:`case_directories`), sorted."""
    return sorted(case_files())


def check_library() -> list[str]:
    """Every case name found (see :func:`case_names`), once the library is known to be there.

    Raises
    ------
    ParameterError
        When the library is missing or holds no case file, in one line saying where
        it was looked for.
    """
    found = library()
    if found is None:
        raise ParameterError(f"the clinical-demo case library is missing: no package {LIBRARY_PACKAGE} and no "
                             f"folder {SOURCE_DIR}; reinstall bio2haptic")
    names = case_names()
    if not names:
        where = found if isinstance(found, Path) else f"package data {LIBRARY_PACKAGE}"
        raise ParameterError(f"the clinical-demo case library ({where}) holds no case files (*.toml); "
                             "reinstall bio2haptic")
    return names


def families(cases: list[Case] | None = None) -> dict[str, list[Case]]:
    """The families the cases declare (``[case] family``): family name -> its cases, by case name.

    Parameters
    ----------
    cases : list of Case, optional
        The cases to group (default: every case of :func:`check_library`).

    Returns
    -------
    dict of str to list of Case
        Every declared family, sorted by name; a case without ``family`` is in none.
        :func:`bio2haptic.family_axis.family_cases` orders a family's members along the
        input they differ in.
    """
    if cases is None:
        cases = [load_case(name) for name in check_library()]
    found: dict[str, list[Case]] = {}
    for case in sorted(cases, key=lambda case: case.name):
        if case.family is not None:
            found.setdefault(case.family, []).append(case)
    return dict(sorted(found.items()))


def find_case(name_or_path: str | Path) -> Traversable:
    """The file of a case given by library name or as a path to a ``.toml`` file."""
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if not path.exists():
            raise ParameterError(f"case file not found: {path}")
        return path
    files = case_files()
    if str(name_or_path) in files:
        return files[str(name_or_path)]
    if not files:
        check_library()
    near = difflib.get_close_matches(str(name_or_path), sorted(files), n=3)
    hint = f"; did you mean {', '.join(near)}?" if near else f"; known cases: {', '.join(sorted(files))}"
    raise ParameterError(f"unknown case {str(name_or_path)!r}{hint}")


def _check_section(where: str, table, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(table, dict):
        raise ParameterError(f"{where} must be a table")
    check_known_keys(where, table, allowed)
    missing = sorted(required - set(table))
    if missing:
        raise ParameterError(f"{where}: missing key(s) {missing}")
    return table


def load_case(name_or_path: str | Path) -> Case:
    """Read and check a case file (by library name or path)."""
    path = find_case(name_or_path)
    try:
        data = tomllib.loads(read_text(path, "a case (TOML)"))
    except tomllib.TOMLDecodeError as error:
        raise ParameterError(f"{path}: not valid TOML ({error})") from None
    _check_section(str(path), data, set(SECTIONS), {"case", "model", "scaling"})
    case = _check_section(f"{path} [case]", data["case"], SECTIONS["case"], {"title", "context", "sources"})
    model = _check_section(f"{path} [model]", data["model"], SECTIONS["model"], {"kind"})
    if model["kind"] not in KINDS:
        raise ParameterError(f"{path} [model]: kind must be one of {list(KINDS)}, got {model['kind']!r}")
    needs_program = model["kind"] in ("infusion", "procedure")
    needs_motion = model["kind"] in ("needle", "procedure")
    schedule = _check_section(f"{path} [schedule]", data.get("schedule", {}), SECTIONS["schedule"],
                              {"program"} if needs_program else set())
    motion = _check_section(f"{path} [motion]", data.get("motion", {}), SECTIONS["motion"])
    if needs_motion and "motion" not in data:
        raise ParameterError(f"{path}: a {model['kind']} case needs a [motion] table")
    scaling = _check_section(f"{path} [scaling]", data["scaling"], SECTIONS["scaling"], {"mode"})
    render = _check_section(f"{path} [render]", data.get("render", {}), SECTIONS["render"])
    try:
        program = tuple((float(d), float(q0), float(q1)) for d, q0, q1 in schedule.get("program", []))
    except (TypeError, ValueError):
        raise ParameterError(f"{path} [schedule]: program must be a list of [duration_s, Q_start_m3_s, "
                             "Q_end_m3_s] triples") from None
    sources = case["sources"]
    if not isinstance(sources, list) or not sources:
        raise ParameterError(f"{path} [case]: sources must be a non-empty list of strings")
    overrides = model.get("overrides", {})
    if not isinstance(overrides, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                  for v in overrides.values()):
        raise ParameterError(f"{path} [model.overrides]: must be a table of numbers, e.g. permeability_m2 = 1e-17")
    for key, kinds in (("mechanisms", ("infusion", "procedure")), ("needle_mechanisms", ("needle", "procedure"))):
        if key in model:
            if model["kind"] not in kinds:
                raise ParameterError(f"{path} [model]: {key} applies to {' and '.join(kinds)} cases, not "
                                     f"{model['kind']}")
            if not isinstance(model[key], list) or not all(isinstance(name, str) for name in model[key]):
                raise ParameterError(f"{path} [model]: {key} must be a list of mechanism names")
    controller = render.get("controller", "hhc")
    if controller not in CONTROLLERS:
        raise ParameterError(f"{path} [render]: controller must be one of {list(CONTROLLERS)}, got {controller!r}")
    playback = render.get("playback_s")
    if playback is not None and (isinstance(playback, bool) or not isinstance(playback, (int, float))):
        raise ParameterError(f"{path} [render]: playback_s must be a number of seconds")
    interactive = _interactive(path, model["kind"], data["interactive"]) if "interactive" in data else None
    family = case.get("family")
    if family is not None and not (isinstance(family, str) and FAMILY_NAME.fullmatch(family)):
        raise ParameterError(f"{path} [case]: family must be a name of lower-case letters, digits and underscores "
                             f"(e.g. \"paper_infusion\"), got {family!r}")
    return Case(
        name=path.name.removesuffix(".toml"), title=str(case["title"]), context=str(case["context"]),
        sources=tuple(str(source) for source in sources), kind=model["kind"],
        infusion_parameters=str(model.get("infusion_parameters", "brain_white_matter")),
        needle_parameters=str(model.get("needle_parameters", "needle_brain")),
        mechanisms=tuple(model["mechanisms"]) if "mechanisms" in model else None,
        needle_mechanisms=tuple(model["needle_mechanisms"]) if "needle_mechanisms" in model else None,
        overrides=dict(overrides), program=program, motion=dict(motion), scaling=dict(scaling),
        controller=controller, playback_s=None if playback is None else float(playback), interactive=interactive,
        path=path, family=family,
    )


def _number(where: str, table: dict, key: str, unit: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{where}: {key} must be a number [{unit}], got {value!r}")
    return float(value)


def _interactive(path, kind: str, table) -> dict:
    """The checked ``[interactive]`` table: the knob drives the needle depth or a syringe's plunger
    (docs/interactive.md); the syringe's bore is checked where it is resolved
    (:func:`bio2haptic.interactive.syringe.syringe_bore_m`)."""
    where = f"{path} [interactive]"
    mode = table.get("mode") if isinstance(table, dict) else None
    if mode not in INTERACTIVE_MODES:
        raise ParameterError(f"{where}: mode must be one of {list(INTERACTIVE_MODES)}, got {mode!r}")
    if kind != INTERACTIVE_MODES[mode]:
        raise ParameterError(f"{where}: the {mode} mode applies to {INTERACTIVE_MODES[mode]} cases only (the knob "
                             f"drives the {'needle depth' if mode == 'needle' else 'plunger'}); this case is kind "
                             f"{kind!r}")
    required, allowed = INTERACTIVE_KEYS[mode]
    _check_section(where, table, allowed, required)
    lead = _number(where, table, "lead_mm_per_turn", "mm per turn")
    low, high = LEAD_RANGE_MM_PER_TURN[mode]
    travel = "needle" if mode == "needle" else "plunger"
    if lead <= 0.0:
        raise ParameterError(f"{where}: lead_mm_per_turn must be positive ({travel} travel per knob turn, "
                             f"{low:g}-{high:g} mm), got {lead:g}")
    if not low <= lead <= high:
        raise ParameterError(f"{where}: lead_mm_per_turn must lie in [{low:g}, {high:g}] mm per turn, got {lead:g}")
    if mode == "syringe":
        if ("syringe" in table) == ("syringe_bore_mm" in table):
            raise ParameterError(f"{where}: give one of syringe (a bore's name) or syringe_bore_mm [mm]")
        if "syringe" in table:
            return {"mode": mode, "lead_mm_per_turn": lead, "syringe": str(table["syringe"])}
        return {"mode": mode, "lead_mm_per_turn": lead,
                "syringe_bore_mm": _number(where, table, "syringe_bore_mm", "mm")}
    z0 = _number(where, table, "z0_m", "m")
    if not -0.05 <= z0 <= 0.0:
        raise ParameterError(f"{where}: z0_m (needle depth at knob angle 0) must lie in [-0.05, 0] m, above or at "
                             f"the tissue surface, got {z0:g}")
    return {"mode": mode, "lead_mm_per_turn": lead, "z0_m": z0}
