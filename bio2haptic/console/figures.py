"""The library's figures: one case's thumbnail and its family side by side, cached on disk.

Drawn from ``pipeline.prepare_reference`` (the reference ``stream`` plays and the checks
that need no closed loop) with the package's standalone matplotlib figures. Each PNG is
named by a hash of everything it is drawn from (the case's fields, the files
``pipeline.case_inputs`` lists, the package version and this module), so an edited case
or parameter file gets a new figure and an old one is never shown for it. The drawing runs in one worker
thread shared by every page of a console: a page asks and is called back, never waits.
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path

from .. import atomic, plots
from ..cases import Case
from ..cli import REPORTED_ERRORS, error_message
from ..perception import overall
from .case_view import STATUS_COLOURS

THUMBNAIL_IN = (5.4, 3.4)  # inches at DPI: 432 x 272 px, about 40 kB
FAMILY_IN = (8.6, 3.4)
DPI = 80
PREPARED_KEPT = 32  # references kept for the next figure (a family redraws its members')


def case_hash(case: Case) -> str:
    """12 hex digits over the case's fields, the files its reference reads, the package version and this code."""
    from ..pipeline import case_inputs
    from ..provenance import package_version

    digest = hashlib.sha256(package_version().encode() + Path(__file__).read_bytes())
    digest.update(repr(dataclasses.replace(case, path=None)).encode())
    for role, path in sorted(case_inputs(case).items()):
        if role != "case" and path is not None:
            digest.update(role.encode() + Path(path).read_bytes())
    return digest.hexdigest()[:12]


def family_members(case: Case, cases: list[Case]) -> list[Case]:
    """The members of the family ``case`` declares (``[case] family``), ordered as ``render --family`` orders
    them (:func:`bio2haptic.family_axis.family_cases`); ``[case]`` alone when it declares none."""
    from ..family_axis import family_cases

    return family_cases(case.family, cases) if case.family else [case]


def draw_case(path: Path, case: Case, reference, checks) -> None:
    """The tissue signal over the torque reference, phases shaded, each check's status in its colour."""
    figure, (top, bottom) = plots.new_figure(2, 1, figsize=THUMBNAIL_IN, sharex=True)
    t = reference.t_s
    top.plot(t, reference.signal, color="0.35", lw=1.0)
    top.set_ylabel(reference.scaling.unit, fontsize=7)
    handles = plots._shade_phases(top, t, reference.phase)
    if handles:
        top.legend(handles=handles, fontsize=5, loc="upper right", ncol=3)
    top.set_title(f"{case.name}: {overall(checks)}", fontsize=8, color=STATUS_COLOURS.get(overall(checks), "k"))
    bottom.plot(t, reference.torque_Nmm, color="tab:blue", lw=1.0)
    bottom.set_ylabel("T_ref [N mm]", fontsize=7)
    bottom.set_xlabel("playback t [s]", fontsize=7)
    for axis in (top, bottom):
        axis.tick_params(labelsize=6)
        axis.grid(alpha=0.3)
    for row, check in enumerate(checks):  # one line each, top right of the torque axis
        bottom.text(0.99, 0.95 - 0.13 * row, f"{check.name.replace('feature: ', '')}: {check.status}",
                    transform=bottom.transAxes, ha="right", va="top", fontsize=6,
                    color=STATUS_COLOURS.get(check.status, "k"))
    figure.savefig(path, dpi=DPI, format="png")


def draw_family(path: Path, family: str, members: list) -> None:
    """The family's torque references on one axis and their tissue signals on the next, one colour each.

    Each member is labelled with the value of the one input the members differ in
    (:func:`bio2haptic.family_axis.family_axis`), the title says which input that is.
    """
    from ..family_axis import family_axis

    along = family_axis([case for case, _, _ in members])
    unit = along.label[along.label.find("[") + 1:-1] if along.label.endswith("]") else ""
    figure, (left, right) = plots.new_figure(1, 2, figsize=FAMILY_IN)
    for index, ((case, reference, checks), colour) in enumerate(zip(members, plots.line_colours(len(members)))):
        every = max(1, reference.t_s.size // 2000)
        t = reference.t_s[::every]
        value = f", {along.values[index]:.3g} {unit}".rstrip() if along.values is not None else ""
        left.plot(t, reference.torque_Nmm[::every], color=colour, lw=1.1,
                  label=f"{case.name}{value} ({overall(checks)})")
        right.plot(t, reference.signal[::every], color=colour, lw=1.1)
    units = sorted({reference.scaling.unit for _, reference, _ in members})
    left.set_title(f"family {family}: torque references", fontsize=8)
    left.set_ylabel("T_ref [N mm]", fontsize=7)
    right.set_title(f"tissue signals; members differ in {along.label}" if along.values is not None else
                    f"tissue signals; {along.reason.split(' (')[0]}", fontsize=8)  # the list of inputs is long
    right.set_ylabel(f"tissue signal [{', '.join(units)}]", fontsize=7)
    for axis in (left, right):
        axis.set_xlabel("playback t [s]", fontsize=7)
        axis.tick_params(labelsize=6)
        axis.grid(alpha=0.3)
    left.legend(fontsize=6, loc="best")
    figure.savefig(path, dpi=DPI, format="png")


class FigureCache:
    """PNG figures of cases in ``folder``, drawn once each by one worker thread."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="console-figures")
        self.lock = threading.Lock()
        self.pending: dict[Path, object] = {}  # a figure being drawn: asked twice, drawn once
        self.prepared: dict[str, tuple] = {}  # case hash -> (case, reference, checks)

    def case_path(self, case: Case) -> Path:
        return self.folder / f"case_{case.name}_{case_hash(case)}.png"

    def family_path(self, members: list[Case]) -> Path:
        digest = hashlib.sha256("".join(case_hash(case) for case in members).encode()).hexdigest()[:12]
        return self.folder / f"family_{members[0].family}_{digest}.png"

    def _prepared(self, case: Case) -> tuple:
        from ..pipeline import prepare_reference

        key = case_hash(case)
        if len(self.prepared) >= PREPARED_KEPT:  # bounded memory: a console may see many uploads
            self.prepared.clear()
        if key not in self.prepared:
            _, reference, checks = prepare_reference(case)
            self.prepared[key] = (case, reference, checks)
        return self.prepared[key]

    def _draw(self, path: Path, draw) -> Path:
        if not path.exists():
            with atomic.outputs() as staging:
                draw(staging.file(path))
        return path

    def case_figure(self, case: Case, doc, done) -> None:
        """``done(path, error_line)`` on ``doc``'s loop once the case's thumbnail exists."""
        self._ask(self.case_path(case), lambda target: draw_case(target, *self._prepared(case)), doc, done)

    def family_figure(self, members: list[Case], doc, done) -> None:
        """``done(path, error_line)`` once the figure of the family ``members`` exists."""
        family = members[0].family
        self._ask(self.family_path(members),
                  lambda target: draw_family(target, family, [self._prepared(case) for case in members]), doc, done)

    def _ask(self, path: Path, draw, doc, done) -> None:
        if path.exists():
            done(path, "")
            return
        with self.lock:
            future = self.pending.get(path)
            if future is None:
                future = self.pending[path] = self.executor.submit(self._draw, path, draw)
                future.add_done_callback(lambda _: self._forget(path))
        future.add_done_callback(partial(self._answer, doc, done))

    def _forget(self, path: Path) -> None:
        with self.lock:
            self.pending.pop(path, None)

    @staticmethod
    def _answer(doc, done, future) -> None:
        if future.cancelled():  # the console is stopping: no page to answer
            return
        error = future.exception()
        if error is None:
            result = (future.result(), "")
        elif isinstance(error, REPORTED_ERRORS):
            result = (None, error_message(error))
        else:  # not the page's input: said in one line all the same, never left at "rendering"
            result = (None, f"the figure could not be drawn: {type(error).__name__}: {error}")
        try:
            doc.add_next_tick_callback(partial(done, *result))
        except Exception:  # the page was closed meanwhile: nobody to tell
            pass

    def close(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)

