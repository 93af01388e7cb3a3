"""The console's library figures (drawn once, cached by content) and its reading of telemetry records."""

import collections
import dataclasses
import threading

import pytest

pytest.importorskip("bokeh", reason="the console needs bokeh (pip install '.[console]')")

from bio2haptic.cases import load_case  # noqa: E402
from bio2haptic.console.figures import FigureCache, family_members  # noqa: E402
from bio2haptic.console.library_view import case_tags, load_library  # noqa: E402
from bio2haptic.family_axis import family_cases  # noqa: E402
from bio2haptic.console.runner import _flags, knob_state  # noqa: E402


class Page:
    """A document's next-tick callbacks run at once, on the test's thread; each answer is kept."""

    def __init__(self):
        self.answers, self.answered = [], threading.Event()

    def add_next_tick_callback(self, callback):
        callback()

    def done(self, path, error):
        self.answers.append((path, error))
        self.answered.set()


def ask(cache: FigureCache, case) -> tuple:
    page = Page()
    cache.case_figure(case, page, page.done)
    assert page.answered.wait(120), "the figure was never drawn"
    return page.answers[0]


def test_a_case_figure_is_drawn_once_and_a_changed_case_gets_its_own(tmp_path):
    cache = FigureCache(tmp_path / "figures")
    case = load_case("needle_fast")
    path, error = ask(cache, case)
    assert error == "" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    drawn_at = path.stat().st_mtime_ns

    page = Page()
    cache.case_figure(case, page, page.done)  # cached: answered at once, not drawn again
    assert page.answers == [(path, "")] and path.stat().st_mtime_ns == drawn_at

    faster = dataclasses.replace(case, motion={**case.motion, "speed_m_s": 2 * case.motion["speed_m_s"]})
    other, error = ask(cache, faster)
    assert error == "" and other != path and other.exists()
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == sorted([path.name, other.name])
    cache.close()


def test_a_family_is_what_the_library_declares_in_the_order_render_uses(tmp_path):
    library = load_library()
    members = family_members(load_case("infusion_low"), library)
    # the paper's three flows, ordered by Q; not every case whose name starts with "infusion"
    assert [case.name for case in members] == ["infusion_low", "infusion_medium", "infusion_high"]
    assert members == family_cases("paper_infusion", library)  # the members render --family renders
    assert [case.name for case in family_members(load_case("cannula_large"), library)] == ["cannula_small",
                                                                                            "cannula_large"]
    assert family_members(load_case("infusion_grey_matter"), library) == [load_case("infusion_grey_matter")]
    tags = case_tags(load_case("infusion_medium"))
    assert "family:paper_infusion" in tags and "family:infusion" not in tags
    assert not any(tag.startswith("family:") for tag in case_tags(load_case("full_procedure")))


def test_a_family_figure_is_drawn_and_a_bad_case_gets_one_line(tmp_path):
    members = family_members(load_case("infusion_low"), load_library())
    cache = FigureCache(tmp_path / "figures")
    page = Page()
    cache.family_figure(members, page, page.done)
    assert page.answered.wait(120)
    path, error = page.answers[0]
    assert error == "" and path.name.startswith("family_paper_infusion_") and path.stat().st_size > 5000

    broken = dataclasses.replace(load_case("infusion_low"), overrides={"permeability_m2": -1.0})
    path, error = ask(cache, broken)
    assert path is None and "permeability" in error and "outside the accepted range" in error and "\n" not in error
    assert not list((tmp_path / "figures").glob("case_infusion_low_*"))  # nothing half-written
    cache.close()


def test_knob_state_is_read_from_telemetry_that_names_it():
    plain = (150.0, 0.4, 151.0, 25.0, 2)  # today's record: T_meas, alpha, T_ref, coil temperature, flags
    assert knob_state(plain) == {} and _flags(plain) == 2
    Record = collections.namedtuple("Record", "T_Nmm alpha T_ref_Nmm coil_C angle_rad speed_rad_s flags")
    named = Record(150.0, 0.4, 151.0, 25.0, 1.25, -0.5, 4)
    assert knob_state(named) == {"angle_rad": 1.25, "speed_rad_s": -0.5} and _flags(named) == 4
