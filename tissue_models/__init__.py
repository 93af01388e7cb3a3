"""Tissue physics in SI units, with no haptics: the infusion and needle-insertion models.

Public names (imported on first use)::

    from tissue_models import InfusionModel, InfusionParameters, FlowSchedule, load_parameter_set
    from tissue_models import NeedleModel, NeedleMotion, load_needle_parameters
"""

from kernel.exports import lazy_exports

_WHERE = {
    "InfusionModel": ".infusion", "InfusionParameters": ".infusion_parameters", "InfusionResult": ".infusion",
    "FlowSchedule": ".schedules",
    "NeedleModel": ".needle", "NeedleMotion": ".needle", "NeedleParameters": ".needle",
    "NeedleResult": ".needle", "load_needle_parameters": ".needle",
    "load_parameter_set": ".parameter_sets", "builtin_sets": ".parameter_sets",
}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
