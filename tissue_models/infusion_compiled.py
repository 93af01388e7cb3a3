"""The infusion model's sensor reading built once per structure, with the tissue's values as inputs.

A fit solves the same structure (mechanisms, grid, permeability law, pump program, output
times) hundreds of times with other values. :meth:`InfusionModel.solve` builds the model's
symbols and a CVODES integrator for every new parameter set: about a third of a 60-cell,
10-minute solve (``benchmarks/diagnose_speed.py``). Here every value of
:class:`InfusionParameters` is a symbol (:func:`~tissue_models.infusion.balance_view`,
the cavity radius moving the grid's nodes), so one integrator per continuous piece of the
pump program serves every parameter set; each solve is one call per piece, with the values
as the integrator's parameters. Same right-hand side, states and tolerances as ``solve``.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import casadi as ca
import numpy as np

from .infusion import InfusionModel, balance_view, piecewise_linear, sensor_reading
from .infusion_parameters import InfusionParameters
from .permeability import PermeabilityLaw
from .schedules import FlowSchedule

NAMES = tuple(f.name for f in dataclasses.fields(InfusionParameters))


class CompiledReading:
    """``model``'s measured pressure [Pa] at ``t_eval_s`` on ``schedule``, for any parameter values.

    ``model`` gives the structure only (mechanisms, grid size and stretching, law); call with
    an :class:`InfusionParameters` of the same structure. Not shared between threads: a
    CasADi integrator call uses the function's own work memory.
    """

    def __init__(self, model: InfusionModel, schedule: FlowSchedule, t_eval_s, *, rtol: float, atol_Pa: float):
        self.mechanisms = model.mechanisms
        self.t_eval_s = np.asarray(t_eval_s, dtype=float)
        # The integrator takes the values' derived coefficients (face conductances, capacitances,
        # moduli), computed once per solve: in its right-hand side they would be recomputed at
        # every evaluation (a third slower than the per-tissue integrator)
        tissue = ca.SX.sym("tissue", len(NAMES))
        view = balance_view(model, dict(zip(NAMES, ca.vertsplit(tissue))))
        derived = [view._conductance_m3_s_Pa, view._capacitance_m3_Pa, view.creep_compliance_m3_Pa,
                   view.law.aggregate_modulus_Pa]
        self.coefficients = ca.Function("coefficients", [tissue], [ca.vertcat(*derived, tissue)])
        symbols = ca.SX.sym("coefficients", self.coefficients.size1_out(0))
        parts = iter(ca.vertsplit(symbols, np.cumsum([0, *(ca.SX(d).numel() for d in derived), len(NAMES)]).tolist()))
        conductance, capacitance, creep, aggregate, values = (next(parts) for _ in range(5))
        p = SimpleNamespace(**dict(zip(NAMES, ca.vertsplit(values))))
        view = SimpleNamespace(**{**vars(view), "parameters": p, "_conductance_m3_s_Pa": conductance,
                                  "_capacitance_m3_Pa": capacitance, "capacitance_m3_Pa": capacitance,
                                  "creep_compliance_m3_Pa": creep,
                                  "law": PermeabilityLaw(model.law.law, aggregate,
                                                         strain_coefficient_M=p.strain_coefficient_M,
                                                         holmes_mow_alpha=p.holmes_mow_alpha,
                                                         solid_fraction_0=p.solid_fraction_0)})
        pressure, flow, time = ca.SX.sym("p_Pa", model.unknowns), ca.SX.sym("Q_m3_s"), ca.SX.sym("t_s")
        net, drained, backflow = InfusionModel.net_inflow(view, pressure, flow)
        volume_scale = ca.sum1(view._capacitance_m3_Pa)  # as solve's: drained and backflow volumes in Pa
        rate = ca.vertcat(net / view._capacitance_m3_Pa, ca.vertcat(drained, backflow) / volume_scale)
        states = ca.vertcat(pressure, ca.SX.sym("v_out_Pa"), ca.SX.sym("v_back_Pa"))
        self.read = model.grid.volumes_m3.size if "line_compliance" in model.mechanisms else 0  # the sensor's node
        self.size = states.numel()
        self.pieces = []  # (integrator, output indices at the piece's start, output indices after it)
        at_rest = True
        for times, flows in schedule.continuous_pieces():
            if at_rest and flows[0] == 0.0:  # as solve: nothing moves until the pump first runs
                pumping = np.flatnonzero(flows > 0.0)
                if not pumping.size:
                    continue
                times, flows = times[pumping[0] - 1:], flows[pumping[0] - 1:]
            at_rest = False
            start, end = float(times[0]), float(times[-1])
            inside = np.flatnonzero((self.t_eval_s >= start) & (self.t_eval_s <= end))
            at_start = inside[self.t_eval_s[inside] == start]
            later = inside[self.t_eval_s[inside] > start]
            grid = self.t_eval_s[later]
            if not grid.size or grid[-1] != end:
                grid = np.append(grid, end)
            ode = ca.substitute(rate, flow, piecewise_linear(time, times, flows))
            integrator = ca.integrator("infusion_compiled", "cvodes",
                                       {"x": states, "p": symbols, "t": time, "ode": ode}, start, grid.tolist(),
                                       {"reltol": rtol, "abstol": atol_Pa, "max_num_steps": 100000})
            self.pieces.append((integrator, at_start, later))

    def __call__(self, parameters: InfusionParameters) -> np.ndarray:
        values = self.coefficients([getattr(parameters, name) for name in NAMES])
        state = ca.DM.zeros(self.size)
        reading = np.zeros(self.t_eval_s.size)
        for integrator, at_start, later in self.pieces:
            try:
                ends = integrator(x0=state, p=values)["xf"]
            except RuntimeError as error:
                raise RuntimeError(f"infusion solver failed: {error}") from None
            reading[at_start] = float(state[self.read])
            reading[later] = ends[self.read, :later.size].full().ravel()
            state = ends[:, -1]
        return sensor_reading(parameters, self.mechanisms, self.t_eval_s, reading)
