"""The floors (docs/architecture.md): kernel at the bottom, tissue_models on it, bio2haptic on both.

Nothing imports upwards: kernel imports neither package, tissue_models never imports bio2haptic.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOORS = ("kernel", "tissue_models", "bio2haptic")  # bottom to top


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("floor", FLOORS[:-1])
def test_no_floor_imports_a_floor_above_it(floor):
    above = set(FLOORS[FLOORS.index(floor) + 1:])
    sources = list((ROOT / floor).rglob("*.py"))
    assert len(sources) >= 4
    offenders = {path.name: sorted(name for name in _imported_modules(path) if name.split(".")[0] in above)
                 for path in sources}
    assert not any(offenders.values()), offenders


def test_tissue_models_holds_physics_only():
    """The toolkit (checks, parameter files, math namespaces, the compile cache) lives in kernel."""
    names = {path.stem for path in (ROOT / "tissue_models").glob("*.py")}
    assert not names & {"validation", "ops", "compile_cache", "parameters"}, names


def test_the_check_sees_imports(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text("import bio2haptic.cli\nfrom bio2haptic import plots\nfrom . import local\n")
    assert _imported_modules(sample) == {"bio2haptic.cli", "bio2haptic"}
