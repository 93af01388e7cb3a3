"""bio2haptic: biomechanical models of brain surgery rendered as torque on an MR-fluid haptic knob.

Public names (imported on first use, so ``import bio2haptic`` is quick)::

    from bio2haptic import load_case, load_knob, render, write
    rendering = render(load_case("infusion_medium"), load_knob("mrf_knob"))
    write(rendering, "out/")

The floors below are ``kernel`` (checks, parameter files, mechanism declarations) and
``tissue_models`` (the tissue physics); see docs/architecture.md.
"""

from kernel.exports import lazy_exports

_WHERE = {
    "Case": ".cases", "load_case": ".cases", "case_names": ".cases",
    "Knob": ".knob", "load_knob": ".knob",
    "Rendering": ".pipeline", "Family": ".pipeline", "render": ".pipeline", "write": ".pipeline",
    "render_family": ".pipeline", "write_family": ".pipeline",
    "Thresholds": ".perception",
    "KINDS": ".kinds", "CONTROLLERS": ".control.registry",
    "read_recording": ".diagnose.recording", "run_diagnosis": ".diagnose.report",
    "stream": ".rig.client", "SimulatedRig": ".rig.simulator", "UdpRig": ".rig.simulator",
    "play_case": ".interactive.play",
}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
