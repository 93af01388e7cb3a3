"""Mechanisms are declared once, in their model module; the CLI, the diagnosis and the docs read them."""

import re
from pathlib import Path

import pytest

from bio2haptic.actuator import damper
from bio2haptic.cli import main
from bio2haptic.diagnose.subjects import subject_for
from bio2haptic.kinds import KINDS
from kernel.mechanisms import Catalogue, Mechanism, MechanismParameter
from kernel.validation import ParameterError

ROOT = Path(__file__).resolve().parents[1]
MARKED = re.compile(r"<!-- mechanisms:(\w+) [^>]*-->\n(.*?)\n<!-- /mechanisms -->", re.S)


@pytest.mark.parametrize("name", list(KINDS))
def test_the_docs_table_is_the_declared_catalogue(name):
    kind = KINDS[name]
    tables = dict(MARKED.findall((ROOT / kind.docs).read_text(encoding="utf-8")))
    assert name in tables, f"{kind.docs} has no <!-- mechanisms:{name} --> table"
    assert tables[name] == kind.catalogue().markdown(), (
        f"{kind.docs}: the {name} mechanism table differs from the declarations; paste the output of "
        f"'bio2haptic mechanisms {name} --markdown' between its markers")


@pytest.mark.parametrize("name", list(KINDS))
def test_every_fit_range_lies_inside_the_parameter_checks(name):
    """A declared fit range is a narrowing of the physical range: both ends are accepted values."""
    subject = subject_for(name)
    for mechanism in KINDS[name].catalogue():
        for parameter in mechanism.parameters:
            for end in (parameter.low, parameter.high):
                assert _accepted(subject, parameter.name, end), (mechanism.name, parameter.name, end)


def _accepted(subject, name, value) -> bool:
    try:
        subject.parameters_with({name: value})
    except ParameterError:
        return False
    return True


def test_a_bad_declaration_is_refused():
    with pytest.raises(ParameterError, match="low < high"):
        MechanismParameter("x_s", "s", 2.0, 1.0)
    with pytest.raises(ParameterError, match="log-scale"):
        MechanismParameter("x_s", "s", 0.0, 1.0)
    with pytest.raises(ParameterError, match="declared twice"):
        Catalogue("m", [Mechanism("a", "one"), Mechanism("a", "two")])


def test_a_mechanism_added_in_its_model_module_appears_everywhere(monkeypatch, capsys):
    """The docs' example (docs/architecture.md, "Add a mechanism"), on the damper."""
    stiction = Mechanism("stiction", "a breakaway force at rest", (MechanismParameter("breakaway_force_N", "N", 0.1, 100.0),))
    monkeypatch.setattr(damper, "CATALOGUE", damper.CATALOGUE.with_mechanism(stiction))

    assert main(["mechanisms", "damper"]) == 0
    listing = capsys.readouterr().out
    assert "stiction" in listing and "breakaway_force_N [N], fit 0.1 .. 100" in listing
    subject = subject_for("damper")
    assert subject.library[-1] == "stiction"
    assert [p.name for p in subject.free_mechanism["stiction"]] == ["breakaway_force_N"]
    assert "| `stiction` | off | yes | a breakaway force at rest |" in KINDS["damper"].catalogue().markdown()
    assert damper.CATALOGUE.check({"stiction"}) == {"stiction"}


def test_unknown_mechanisms_are_named_with_the_known_ones():
    with pytest.raises(ParameterError, match=r"unknown damper mechanism\(s\) \['stiction'\]; known: \['hysteresis'"):
        damper.CATALOGUE.check({"stiction"})


def test_the_listing_covers_every_kind(capsys):
    assert main(["mechanisms"]) == 0
    out = capsys.readouterr().out
    for name, kind in KINDS.items():
        assert f"{name} ({kind.model})" in out
        for mechanism in kind.catalogue():
            assert mechanism.name in out
