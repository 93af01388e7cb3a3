"""The tissue parameter sets shipped with the models (``tissue_models/parameters/NAME.toml``)."""

from __future__ import annotations

from pathlib import Path

from kernel.parameters import ParameterLibrary

TISSUE_SETS = ParameterLibrary(Path(__file__).with_name("parameters"))

builtin_sets = TISSUE_SETS.names
resolve = TISSUE_SETS.resolve
read_toml = TISSUE_SETS.read_toml
load_parameter_set = TISSUE_SETS.load
