"""The blind benchmark as files for ``diagnose-batch``: each case's recordings and one manifest.

Each case becomes ``NAME.parquet`` (the recording) and ``NAME_holdout.parquet`` (its
held-out recording; Parquet keeps every float64 exactly, so the diagnosis sees the very
numbers :func:`.blind.generate` made). The manifest names the pair and the subject, never
the label: ``kind`` for needle, actuator and damper cases (their base formulation, as
:func:`.blind.run_case` diagnoses them) and, for infusion cases, :data:`INFUSION_CASE`, a
case of the default white-matter parameters without overrides, whose nominal mechanisms
are the infusion model's (``tissue_models.infusion.DEFAULT_MECHANISMS``), as
:func:`.blind._nominal` asks.
"""

from __future__ import annotations

import csv
from pathlib import Path

from .blind import BlindCase, generate

INFUSION_CASE = "blind_infusion.toml"
INFUSION_CASE_TOML = """\
[case]
title = "Blind benchmark: the infusion subject's nominal model"
context = "The diagnosis subject of the blind infusion cases: the default white-matter set, no overrides."
sources = ["tissue_models/parameters/brain_white_matter.toml", "bio2haptic/benchmarks/blind.py"]

[model]
kind = "infusion"
infusion_parameters = "brain_white_matter"

[schedule]
program = [[600.0, 1e-10, 1e-10], [600.0, 0.0, 0.0]]

[scaling]
mode = "physical"
gain = 56.0
"""


def case_name(case: BlindCase) -> str:
    """The file stem of a blind case's recordings and report: ``KIND_SEED``."""
    return f"{case.kind}_{case.seed}"


def write_case(case: BlindCase, folder: str | Path) -> tuple | None:
    """Write a case's recording and held-out recording into ``folder``; its true effect window [s] or None."""
    recording, holdout, window = generate(case)
    folder = Path(folder)
    recording.table.to_parquet(folder / f"{case_name(case)}.parquet", index=False)
    holdout.table.to_parquet(folder / f"{case_name(case)}_holdout.parquet", index=False)
    return window


def write_manifest(folder: str | Path, selected: list[BlindCase]) -> Path:
    """The manifest of ``selected`` (whose files :func:`write_case` wrote) and the infusion case, in ``folder``."""
    folder = Path(folder)
    (folder / INFUSION_CASE).write_text(INFUSION_CASE_TOML, encoding="utf-8")
    manifest = folder / "manifest.csv"
    with open(manifest, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["recording", "holdout", "kind", "case"])
        for case in selected:
            infusion = case.kind == "infusion"
            writer.writerow([f"{case_name(case)}.parquet", f"{case_name(case)}_holdout.parquet",
                             "" if infusion else case.kind, INFUSION_CASE if infusion else ""])
    return manifest
