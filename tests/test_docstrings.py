"""Every public function and class has a docstring: the packages' exports and the public modules' names.

Read from the source (ast), so a dataclass's generated ``__doc__`` does not count as one.
"""

import ast
import importlib
import inspect
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOORS = ("kernel", "tissue_models", "bio2haptic")
PACKAGES = ("bio2haptic", "tissue_models", "bio2haptic.diagnose", "bio2haptic.actuator",
            "bio2haptic.rig")


def _public_modules():
    for floor in FLOORS:
        for path in sorted((ROOT / floor).rglob("*.py")):
            relative = path.relative_to(ROOT).as_posix()
            if any(part.startswith("_") and part != "__init__.py" for part in path.relative_to(ROOT).parts):
                continue
            yield relative, ast.parse(path.read_text(encoding="utf-8"))


def _undocumented(tree) -> list[str]:
    return [node.name for node in tree.body
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and not node.name.startswith("_") and ast.get_docstring(node) is None]


def test_every_public_module_has_a_docstring():
    missing = [name for name, tree in _public_modules() if ast.get_docstring(tree) is None]
    assert missing == []


def test_every_public_function_and_class_has_a_docstring():
    modules = list(_public_modules())
    assert len(modules) > 80  # 105 with the rig and console packages
    missing = {name: gaps for name, tree in modules if (gaps := _undocumented(tree))}
    assert missing == {}


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_function_and_class_has_a_docstring(package):
    module = importlib.import_module(package)
    missing = []
    for name in module.__all__:
        value = getattr(module, name)
        if not (inspect.isfunction(value) or inspect.isclass(value)):
            continue  # a constant such as KINDS
        tree = ast.parse(Path(inspect.getsourcefile(value)).read_text(encoding="utf-8"))
        found = [node for node in tree.body if getattr(node, "name", None) == value.__name__]
        if not found or ast.get_docstring(found[0]) is None:
            missing.append(name)
    assert missing == []


def test_the_check_sees_a_missing_docstring():
    tree = ast.parse('def shown():\n    """Said."""\n\ndef bare():\n    pass\n\nclass Plain:\n    x: int\n'
                     "def _private():\n    pass\n")
    assert _undocumented(tree) == ["bare", "Plain"]
