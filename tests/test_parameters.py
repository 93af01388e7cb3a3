"""Parameter files: exact keys, a source for every value, frozen values."""

import dataclasses
import tomllib

import pytest

from tissue_models.infusion import InfusionParameters
from kernel.parameters import ParameterError, parse_parameter_table
from tissue_models.parameter_sets import TISSUE_SETS, builtin_sets, load_parameter_set

PARAMETER_DIR = TISSUE_SETS.folder


def _document():
    return tomllib.loads((PARAMETER_DIR / "brain_white_matter.toml").read_text())


def test_builtin_set_loads_with_meta_and_sources():
    loaded = load_parameter_set("brain_white_matter", InfusionParameters)
    assert loaded.meta.doi and loaded.meta.source
    assert set(loaded.sources) == {field.name for field in dataclasses.fields(InfusionParameters)}
    assert all(len(text) > 20 for text in loaded.sources.values())
    with pytest.raises(dataclasses.FrozenInstanceError):
        loaded.values.permeability_m2 = 1e-16


def test_unknown_key_is_rejected():
    document = _document()
    document["parameters"]["permeability_mm2"] = 1e-11
    with pytest.raises(ParameterError, match=r"unknown keys \['permeability_mm2'\]"):
        parse_parameter_table(document, InfusionParameters, "test")


def test_missing_key_is_rejected():
    document = _document()
    del document["parameters"]["poisson_ratio"]
    with pytest.raises(ParameterError, match=r"missing keys \['poisson_ratio'\]"):
        parse_parameter_table(document, InfusionParameters, "test")


def test_value_without_source_is_rejected():
    document = _document()
    del document["sources"]["youngs_modulus_Pa"]
    with pytest.raises(ParameterError, match=r"\[parameters\] sources: missing keys \['youngs_modulus_Pa'\]"):
        parse_parameter_table(document, InfusionParameters, "test")


def test_meta_is_required():
    document = _document()
    del document["meta"]["doi"]
    with pytest.raises(ParameterError, match=r"\[meta\]: missing keys \['doi'\]"):
        parse_parameter_table(document, InfusionParameters, "test")


def test_file_errors_are_parameter_errors(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("[meta\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_parameter_set(broken, InfusionParameters)
    with pytest.raises(ParameterError, match="not found"):
        load_parameter_set(tmp_path / "absent.toml", InfusionParameters)
    with pytest.raises(ParameterError, match="built-in sets"):
        load_parameter_set("no_such_tissue", InfusionParameters)


def test_every_builtin_set_is_listed():
    assert "brain_white_matter" in builtin_sets()


def test_tables_must_be_tables():
    document = _document()
    document["parameters"] = 5
    with pytest.raises(ParameterError, match=r"\[parameters\] must be a table"):
        parse_parameter_table(document, InfusionParameters, "test")
