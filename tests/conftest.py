import pytest

from tissue_models.infusion import InfusionParameters
from tissue_models.parameter_sets import load_parameter_set


@pytest.fixture(scope="session")
def white_matter() -> InfusionParameters:
    return load_parameter_set("brain_white_matter", InfusionParameters).values
