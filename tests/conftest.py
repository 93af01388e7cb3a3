import os

import pytest

from tissue_models.infusion import InfusionParameters
from tissue_models.parameter_sets import load_parameter_set


@pytest.fixture(scope="session")
def white_matter() -> InfusionParameters:
    return load_parameter_set("brain_white_matter", InfusionParameters).values


@pytest.fixture(scope="module")
def knob():
    """The default knob: (plant, actuator parameters, HHC tables)."""
    from bio2haptic.knob import load_knob

    return load_knob()


@pytest.fixture(scope="module")
def hhc(knob):
    """The paper's HHC on the default knob."""
    from bio2haptic.loop import make_controller

    plant, parameters, tables = knob
    return make_controller("hhc", parameters, tables)


@pytest.fixture(autouse=True)
def scheduling_left_as_found():
    """No test leaves the test process at another scheduling policy: a stream in its main thread once left
    SCHED_FIFO behind, inherited by every later subprocess (a browser then spun at real-time priority)."""
    before = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    yield
    if before is not None:
        assert os.sched_getscheduler(0) == before, "a test left the test process at another scheduling policy"
