"""Sweep a case over its tissue parameters on a Dask cluster: a grid or a Latin hypercube.

Each point is the case with some of its values replaced:

* ``Q`` (``flow_rate_m3_s``) — the pump program scaled so that its largest flow rate is
  this value [m^3/s] (a constant-rate program infuses at exactly this rate); infusion
  and procedure cases;
* ``kappa`` (``permeability_m2``) and every other field of the case's infusion parameter
  set (``youngs_modulus_Pa``, ``cavity_radius_m``, ...) — a case override; infusion and
  procedure cases;
* the needle motion's ``depth_m``, ``speed_m_s``, ``hold_s``, ... — needle and procedure
  cases.

Every point gets the tissue signal, its torque reference and the perceptual checks that
need no closed loop (range, features, feasibility); with ``render`` also the closed loop
on the knob model, its fidelity check and tracking RMSE. The table has one row per point
(inputs, ``peak_Nmm``, ``plateau_Nmm``, ``check_*`` statuses, ``verdict``, ``rmse_Nmm``
with render, ``seconds``, ``error``); the figure draws a line for one parameter and a
heatmap for two.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io as text_io
import itertools
import json
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bio2haptic import atomic
from bio2haptic.cases import Case
from bio2haptic.family_axis import LABELS
from bio2haptic.io import refuse_overwrite
from tissue_models.infusion import InfusionParameters
from kernel.validation import ParameterError

from ..progress import Progress

MAX_POINTS = 10_000
FLOW = "flow_rate_m3_s"
ALIASES = {"Q": FLOW, "kappa": "permeability_m2"}
MOTION = ("depth_m", "speed_m_s", "hold_s", "retraction_speed_m_s", "start_m", "acceleration_m_s2", "rest_s")
OUTPUTS = ("sweep.parquet", "sweep.csv", "sweep.json", "sweep.png")


@dataclass(frozen=True)
class Axis:
    """One varied parameter: ``points`` values from ``start`` to ``stop``, evenly or log-spaced."""

    name: str  # the parameter's full name (an alias resolved)
    start: float
    stop: float
    points: int | None  # None: a Latin hypercube draws the values
    log: bool

    def values(self) -> np.ndarray:
        spaced = (np.geomspace if self.log else np.linspace)(self.start, self.stop, self.points)
        # to 12 digits: the grid's 1e-10 is written 1e-10, not its float rounding 9.999999999999999e-11
        return np.array([float(f"{value:.12g}") for value in spaced])

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Place(s) in [0, 1] of the range -> value(s)."""
        if self.log:
            return self.start * (self.stop / self.start) ** u
        return self.start + (self.stop - self.start) * u


def axis_label(name: str) -> str:
    """A swept parameter's axis label in words with its unit ("peak flow Q [m³/s]"), else its name (which
    ends in its unit)."""
    key = "flow.Q_peak_m3_s" if name == FLOW else f"motion.{name}" if name in MOTION else f"infusion.{name}"
    return LABELS.get(key, name)


def _scale(axis, which: str, swept: Axis) -> None:
    """A panel's scale and label along one swept parameter; linear ticks as plain numbers (5e-11, 1e-10),
    not as multiples of an offset written at the axis' end."""
    getattr(axis, f"set_{which}scale")("log" if swept.log else "linear")
    getattr(axis, f"set_{which}label")(axis_label(swept.name))
    if not swept.log:
        from matplotlib.ticker import FuncFormatter

        getattr(axis, f"{which}axis").set_major_formatter(FuncFormatter(lambda value, _: f"{value:.3g}"))


def _label_plane(axis, x, y) -> None:
    """Scales and labels of a two-parameter panel."""
    _scale(axis, "x", x)
    _scale(axis, "y", y)


def parameter_names(case: Case) -> list[str]:
    """The names a sweep of ``case`` can vary, aliases first."""
    names = []
    if case.kind != "needle":
        names += ["Q", "kappa", FLOW] + [field.name for field in dataclasses.fields(InfusionParameters)]
    if case.kind != "infusion":
        names += list(MOTION)
    return names


def parse_vary(text: str, case: Case, *, samples: int | None = None) -> Axis:
    """``NAME=START:STOP:N[:log]`` (``N`` left out with ``samples``) -> an :class:`Axis`, checked."""
    name, equals, spec = text.partition("=")
    name = name.strip()
    usage = "NAME=START:STOP:N[:log]" if samples is None else "NAME=START:STOP[:log]"
    if not equals or not name:
        raise ParameterError(f"--vary needs {usage}, got {text!r}")
    allowed = parameter_names(case)
    if name not in allowed:
        raise ParameterError(f"--vary {name}: not a parameter of the {case.kind} case {case.name!r}; "
                             f"allowed: {', '.join(allowed)}")
    fields = spec.split(":")
    log = fields[-1].strip().lower() == "log"
    if log:
        fields = fields[:-1]
    if len(fields) not in (2, 3):
        raise ParameterError(f"--vary {name}: needs {usage}, got {text!r}")
    try:
        start, stop = float(fields[0]), float(fields[1])
    except ValueError:
        raise ParameterError(f"--vary {name}: START and STOP must be numbers, got {fields[0]!r} and {fields[1]!r}") \
            from None
    points = None
    if len(fields) == 3:
        if samples is not None:
            raise ParameterError(f"--vary {name}: give N points per parameter for a grid or --samples for a Latin "
                                 "hypercube, not both")
        try:
            points = int(fields[2])
        except ValueError:
            raise ParameterError(f"--vary {name}: N must be a whole number of points, got {fields[2]!r}") from None
        if points < 2:
            raise ParameterError(f"--vary {name}: N must be at least 2 points, got {points}")
    elif samples is None:
        raise ParameterError(f"--vary {name}: needs N, the number of points ({usage}), or give --samples")
    if not (math.isfinite(start) and math.isfinite(stop)) or not start < stop:
        raise ParameterError(f"--vary {name}: START must be below STOP (both finite), got {start:g} and {stop:g}")
    if log and start <= 0.0:
        raise ParameterError(f"--vary {name}: a log range needs START > 0, got {start:g}")
    return Axis(ALIASES.get(name, name), start, stop, points, log)


def check_axes(axes: list[Axis], samples: int | None) -> int:
    """The number of points; a ParameterError for a repeated parameter or too many points."""
    if not axes:
        raise ParameterError("give at least one --vary NAME=START:STOP:N")
    names = [axis.name for axis in axes]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ParameterError(f"--vary names {', '.join(repeated)} more than once")
    if samples is not None:
        if samples < 2:
            raise ParameterError(f"--samples must be at least 2 points, got {samples}")
        total = samples
    else:
        total = math.prod(axis.points for axis in axes)
    if total > MAX_POINTS:
        raise ParameterError(f"the sweep has {total} points; at most {MAX_POINTS} are allowed")
    return total


def sweep_points(axes: list[Axis], samples: int | None = None, seed: int = 0) -> pd.DataFrame:
    """The points: the full grid of every axis's values, or a Latin hypercube of ``samples`` points."""
    if samples is None:
        grid = list(itertools.product(*(axis.values() for axis in axes)))
        return pd.DataFrame(grid, columns=[axis.name for axis in axes])
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d=len(axes), seed=np.random.default_rng(seed)).random(samples)
    return pd.DataFrame({axis.name: axis.from_unit(unit[:, index]) for index, axis in enumerate(axes)})


def case_at(case: Case, point: dict) -> Case:
    """The case with the point's values in place (see the module's docstring)."""
    overrides = dict(case.overrides)
    motion = dict(case.motion)
    program = case.program
    for name, value in point.items():
        value = float(value)
        if name == FLOW:
            peak = max(max(start, end) for _, start, end in case.program)
            if peak <= 0.0:
                raise ParameterError(f"case {case.name!r}: its pump program never infuses, so Q cannot be set")
            program = tuple((duration, start / peak * value, end / peak * value)
                            for duration, start, end in case.program)
        elif name in MOTION:
            motion[name] = value
        else:
            overrides[name] = value
    label = ",".join(f"{name}={float(value):.4g}" for name, value in point.items())
    return dataclasses.replace(case, name=f"{case.name}[{label}]", overrides=overrides, motion=motion,
                               program=program)


def check_ends(case: Case, axes: list[Axis]) -> None:
    """Refuse now a range whose ends the model refuses (each end with the other parameters as in the case)."""
    from bio2haptic.tissue import case_parameters
    from tissue_models.needle import NeedleMotion
    from tissue_models.schedules import FlowSchedule

    for axis in axes:
        for value in (axis.start, axis.stop):
            moved = case_at(case, {axis.name: value})
            try:
                case_parameters(moved)
                if axis.name == FLOW:
                    if value <= 0.0:
                        raise ParameterError(f"flow rate Q [m^3/s] must be positive, got {value:g}")
                    FlowSchedule.from_program(moved.program)
                if axis.name in MOTION:
                    NeedleMotion.standard(**moved.motion)
            except (ParameterError, TypeError) as error:
                raise ParameterError(f"--vary {axis.name}: {value:g} is out of range: {error}") from None


def _column(check_name: str) -> str:
    return "check_" + re.sub(r"[^a-z0-9]+", "_", check_name.lower()).strip("_")


def evaluate(case: Case, point: dict, *, render: bool = False, controller: str | None = None,
             seed: int = 0, actuator: str = "mrf_knob") -> dict:
    """One point of a sweep (a worker's task): the row of the table, or its error."""
    from bio2haptic import perception, pipeline
    from bio2haptic.knob import check_controller, load_knob
    from bio2haptic.tissue import plateau_Nmm

    started = time.perf_counter()
    row = {name: float(value) for name, value in point.items()}
    try:
        with contextlib.redirect_stderr(text_io.StringIO()):
            moved = case_at(case, point)
            chosen = check_controller(controller or moved.controller)
            tissue, reference, checks = pipeline.prepare_reference(moved, chosen, load_knob(actuator))
            rmse = math.nan
            if render:
                loop, _ = load_knob(actuator).closed_loop(chosen)
                run = loop.simulate(reference.torque_Nmm, seed=seed, engine="compiled")
                checks.append(perception.fidelity_check(run.T_ref_Nmm, run.T_Nmm, perception.Thresholds()))
                rmse = float(np.sqrt(np.mean((run.T_Nmm - run.T_ref_Nmm) ** 2)))
    except Exception as error:  # one point's failure is a row of the table, never the end of the sweep
        message = "; ".join(line.strip() for line in str(error).splitlines() if line.strip())
        row.update(error=message or type(error).__name__, seconds=time.perf_counter() - started)
        return row
    row.update(peak_Nmm=float(np.max(reference.torque_Nmm)), plateau_Nmm=plateau_Nmm(tissue, reference))
    row.update({_column(check.name): check.status for check in checks})
    row["verdict"] = perception.overall(checks)
    if render:
        row["rmse_Nmm"] = rmse
    row.update(seconds=time.perf_counter() - started, error=None)
    return row


def run_sweep(case: Case, axes: list[Axis], out: str | Path, *, client, samples: int | None = None, seed: int = 0,
              render: bool = False, controller: str | None = None, actuator: str = "mrf_knob",
              force: bool = False, progress_stream=None) -> tuple[pd.DataFrame, list[Path]]:
    """Evaluate ``case`` at every point on the ``client``'s cluster; write the table and the figure.

    Parameters
    ----------
    case : Case
        The case swept.
    axes : list of Axis
        The parameters varied (see :func:`parse_vary`).
    out : str or Path
        Folder for ``sweep.parquet``, ``sweep.csv``, ``sweep.json`` (what was swept, with
        provenance) and ``sweep.png``; all four appear together or none.
    client : dask.distributed.Client
        Where the points run.
    samples : int, optional
        A Latin hypercube of this many points (seeded by ``seed``) instead of the grid.
    render : bool
        Also run the closed loop on the knob model (fidelity check, tracking RMSE).

    Returns
    -------
    (pandas.DataFrame, list of Path)
        The table, one row per point in the points' order, and the files written.
    """
    from dask.distributed import as_completed

    from bio2haptic.tissue import case_parameters
    from bio2haptic.provenance import provenance

    from .warmup import warm_up

    out = Path(out)
    total = check_axes(axes, samples)
    check_ends(case, axes)
    files = [out / name for name in OUTPUTS]
    refuse_overwrite(files, force)
    points = sweep_points(axes, samples, seed)
    progress = Progress(total, "point", progress_stream)
    # each worker builds the knob (and a rendering sweep's closed loop) before its first point, all at once
    rendered_with = (controller or case.controller) if render else None
    warmed_s = warm_up(client, "sweep", actuator=actuator, controller=rendered_with)
    progress.say(f"workers warmed up in {warmed_s:.1f} s")
    progress.bar.reset(total=total)  # the ETA counts from here
    futures = {client.submit(evaluate, case, row, render=render, controller=controller, seed=seed,
                             actuator=actuator, pure=False): index
               for index, row in enumerate(points.to_dict(orient="records"))}
    rows: dict[int, dict] = {}
    with progress:
        for future in as_completed(futures):
            index = futures[future]
            try:
                rows[index] = future.result()
            except Exception as error:  # the worker died or could not run the task
                rows[index] = {**points.iloc[index].to_dict(),
                               "error": f"worker failed: {type(error).__name__}: {error}"}
            future.release()
            label = ", ".join(f"{name} {value:.4g}" for name, value in points.iloc[index].items())
            progress.step(label, "failed" if rows[index].get("error") else "done")
    table = pd.DataFrame([rows[index] for index in range(total)])
    if "plateau_Nmm" not in table:
        raise RuntimeError(f"every point of the sweep failed; the first: {table['error'].iloc[0]}")
    ordered = [axis.name for axis in axes] + [name for name in ("peak_Nmm", "plateau_Nmm") if name in table]
    ordered += sorted(name for name in table if name.startswith("check_"))
    ordered += [name for name in ("verdict", "rmse_Nmm", "seconds", "error") if name in table]
    table = table[ordered]
    record = {"case": case.name, "case_file": str(case.path) if case.path else None,
              "axes": [dataclasses.asdict(axis) for axis in axes], "samples": samples, "seed": seed,
              "render": render, "controller": controller or case.controller, "actuator": actuator,
              "points": total, "failed": int(table["error"].notna().sum()),
              "provenance": provenance(inputs={"case": case.path}, parameters=case_parameters(case), seed=seed)}
    with atomic.outputs() as staging:
        folder = staging.folder(out)
        table.to_parquet(folder / OUTPUTS[0], index=False)
        table.to_csv(folder / OUTPUTS[1], index=False)
        (folder / OUTPUTS[2]).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
        sweep_figure(folder / OUTPUTS[3], case, table, axes, gridded=samples is None)
    return table, files


def _edges(axis: Axis) -> np.ndarray:
    """Cell edges around a grid axis's values: midpoints (geometric on a log axis), the ends mirrored."""
    values = np.log(axis.values()) if axis.log else axis.values()
    middle = 0.5 * (values[1:] + values[:-1])
    edges = np.concatenate([[2 * values[0] - middle[0]], middle, [2 * values[-1] - middle[-1]]])
    return np.exp(edges) if axis.log else edges


def _pair_plot(ok: pd.DataFrame, axes: list[Axis], new_figure) -> list:
    """Every pair of parameters as a scatter coloured by the plateau; the plateau against each on the diagonal."""
    n = len(axes)
    figure, grid = new_figure(n, n, figsize=(2.8 * n + 1.2, 2.8 * n), squeeze=False)
    points = None
    for row, y in enumerate(axes):
        for column, x in enumerate(axes):
            axis = grid[row][column]
            if row == column:
                axis.plot(ok[x.name], ok["plateau_Nmm"], "o", ms=3)
                _scale(axis, "x", x)
                axis.set_ylabel("plateau [N·mm]", fontsize=8)
            else:
                points = axis.scatter(ok[x.name], ok[y.name], c=ok["plateau_Nmm"], cmap="viridis", s=12)
                _label_plane(axis, x, y)
                axis.yaxis.label.set_fontsize(8)
            axis.xaxis.label.set_fontsize(8)
            axis.tick_params(labelsize=7)
    if points is not None:
        figure.colorbar(points, ax=[axis for row in grid for axis in row], label="plateau torque [N·mm]")
    return [axis for row in grid for axis in row]


def sweep_figure(path: Path, case: Case, table: pd.DataFrame, axes: list[Axis], *, gridded: bool) -> None:
    """Plateau (and peak) torque against the parameters: a line for one, a heatmap for two, a pair plot for more."""
    from bio2haptic.plots import new_figure

    ok = table[table["error"].isna()] if "plateau_Nmm" in table else table.iloc[0:0]
    if len(axes) == 2 and gridded:
        figure, axis = new_figure(figsize=(6.4, 5.0))
        x, y = axes
        grid = ok.pivot_table(index=y.name, columns=x.name, values="plateau_Nmm")
        grid = grid.reindex(index=y.values(), columns=x.values())
        mesh = axis.pcolormesh(_edges(x), _edges(y), grid.to_numpy(), shading="flat", cmap="viridis")
        figure.colorbar(mesh, ax=axis, label="plateau torque [N·mm]")
        _label_plane(axis, x, y)
        panels = [axis]
    elif len(axes) == 2:
        figure, axis = new_figure(figsize=(6.4, 5.0))
        x, y = axes
        points = axis.scatter(ok[x.name], ok[y.name], c=ok["plateau_Nmm"], cmap="viridis", s=25)
        figure.colorbar(points, ax=axis, label="plateau torque [N·mm]")
        _label_plane(axis, x, y)
        panels = [axis]
    elif len(axes) > 2:
        panels = _pair_plot(ok, axes, new_figure)
        figure = panels[0].figure
    else:
        figure, panels = new_figure(1, len(axes), figsize=(5.4 * len(axes), 4.0), squeeze=False, sharey=True)
        panels = list(panels[0])
        for axis, swept in zip(panels, axes):
            ordered = ok.sort_values(swept.name)
            style = "o-" if len(axes) == 1 else "o"
            axis.plot(ordered[swept.name], ordered["plateau_Nmm"], style, label="plateau")
            axis.plot(ordered[swept.name], ordered["peak_Nmm"], style, alpha=0.6, label="peak")
            failed = ordered[ordered["verdict"] == "fail"]
            if len(failed):
                axis.plot(failed[swept.name], failed["plateau_Nmm"], "x", color="tab:red", ms=9,
                          label="a perceptual check fails")
            _scale(axis, "x", swept)
            axis.grid(alpha=0.3)
        panels[0].set_ylabel("torque [N·mm]")
        panels[0].legend(fontsize=8)
    panels[0].set_title(f"sweep of {case.name}: {len(ok)} of {len(table)} points", fontsize=10)
    figure.savefig(path, dpi=120, format="png")
