"""The knob's actuator: the PWM-driven MR-fluid brake model and the linear MR damper model.

Public names (imported on first use): ``ActuatorModel``, ``load_actuator_model``,
``ActuatorParameters``, ``load_actuator_parameters``.
"""

from kernel.exports import lazy_exports

_WHERE = {"ActuatorModel": ".plant", "load_actuator_model": ".plant",
          "ActuatorParameters": ".parameters", "load_actuator_parameters": ".parameters"}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
