"""The console in a real browser (headless Chromium), against a simulated rig on loopback.

One walk through a demo: the library, a case, a stream with the live plot, STOP, the
recording's diagnosis; bad input from the page; closing the page stops a stream.
Screenshots of each view go to the test's tmp folder and must not be blank.
"""

import html
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pandas as pd
import pytest

from bio2haptic import pipeline
from bio2haptic.cases import load_case
from bio2haptic.cli import main
from bio2haptic.console.runner import StreamRunner
from bio2haptic.console.security import is_loopback, parse_listen
from bio2haptic.rig import protocol as p
from kernel.validation import ParameterError

from console_browser import Page, chromium

KEY = b"console-test-key-0123456789abcdef"
ROOT = Path(__file__).resolve().parents[1]
MIN_VARIANCE = 1e-3  # a blank (one-colour) screenshot has 0
# Each test takes 10-90 s on a loaded machine; one that hangs (a browser that stops answering)
# fails after this instead of holding the suite
pytestmark = pytest.mark.timeout(400)
STREAM_ATTEMPTS = 3  # streams tried: on a loaded machine one may end before the test presses STOP


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def key(tmp_path_factory):
    path = tmp_path_factory.mktemp("key") / "key"
    path.write_bytes(KEY)
    path.chmod(0o600)
    return path


def started(argv, cwd: Path, expect: str):
    """A bio2haptic command in its own process, once it printed its first line (which must hold ``expect``).

    Its stderr goes to a file (a pipe nobody reads would fill and stall it).
    """
    errors = open(cwd / f"{argv[0]}.stderr", "w+")
    process = subprocess.Popen([sys.executable, "-m", "bio2haptic", *argv], cwd=cwd, text=True,
                               env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, stderr=errors)
    process.errors = errors
    line = process.first_line = process.stdout.readline()
    if expect not in line:
        ended(process, signal.SIGKILL)
        raise AssertionError(f"{argv[0]} did not start: {line}{Path(errors.name).read_text()}")
    return process


def ended(process, how=signal.SIGINT) -> str:
    """Stop a process started by ``started`` as Ctrl-C would; its stderr, which must hold no traceback."""
    process.send_signal(how)
    process.communicate(timeout=30)
    process.errors.close()
    stderr = Path(process.errors.name).read_text()
    assert how != signal.SIGINT or "Traceback" not in stderr, stderr
    return stderr


@pytest.fixture(scope="module")
def rig(key, tmp_path_factory):
    """The simulated rig in its own process (console_rig.py: a watchdog long enough for a loaded machine)."""
    folder = tmp_path_factory.mktemp("rig")
    errors = open(folder / "rig.stderr", "w+")
    process = subprocess.Popen([sys.executable, str(ROOT / "tests" / "console_rig.py"), str(key)], text=True,
                               env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, stderr=errors)
    process.errors = errors
    line = process.stdout.readline()
    assert line.startswith("rig listening on "), Path(errors.name).read_text()
    yield line.split()[-1]
    ended(process)


@pytest.fixture(scope="module")
def console(rig, key, tmp_path_factory):
    folder = tmp_path_factory.mktemp("console")
    port = free_port()
    process = started(["console", "--rig", rig, "--key-file", str(key), "--listen", f"127.0.0.1:{port}",
                       "--out", str(folder / "runs")], folder, f"http://127.0.0.1:{port}/ (loopback only)")
    yield f"http://127.0.0.1:{port}/", folder / "runs"
    ended(process)


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module's page tests (a second page is a tab of it)."""
    driver = chromium()
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def page(console, browser):
    browser.get(console[0])
    return Page(browser)


def wait_for(condition, what: str, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def summaries(runs: Path, case: str) -> set[Path]:
    return set(runs.glob(f"{case}_*.json"))


def summary_of(runs: Path, case: str, before: set[Path], timeout_s: float = 30.0) -> tuple[Path, dict]:
    """The recording and summary of the stream of ``case`` that ended after ``before`` was listed."""
    wait_for(lambda: summaries(runs, case) - before, f"the summary of the {case} stream", timeout_s)
    summary = max(summaries(runs, case) - before)  # named by their start time
    return summary.with_suffix(".csv"), json.loads(summary.read_text())


def start_stream(page) -> None:
    """Press Stream on the open case and wait until the rig runs it (or it already ended)."""
    page.click(".bk-tab", "Case", in_model="tabs")
    page.click("button", "Stream to the rig", in_model="stream")
    page.wait(lambda: re.search("running <b>yes|stream ended", page.model_text("live-status")),
              "the rig to run the stream")


def stream_and_stop(page, runs: Path, tmp_path: Path) -> tuple[Path, dict]:
    """Stream the open case (needle_slow), watch the live plot grow, press STOP; the recording and summary.

    On a loaded machine the browser can be slow enough that the 50 s stream ends before the
    test presses STOP (the page then says how it ended): another stream is started.
    """
    from selenium.common.exceptions import ElementClickInterceptedException, ElementNotInteractableException

    for attempt in range(1, STREAM_ATTEMPTS + 1):
        before, started = summaries(runs, "needle_slow"), time.monotonic()
        start_stream(page)
        first = page.wait(lambda: page.source_length("live-telemetry"), "the live plot's first points")
        page.wait(lambda: page.source_length("live-telemetry") > first
                  or "stream ended" in page.model_text("live-status"), "the live plot to update")
        updated = time.monotonic()
        try:  # at once: on a loaded machine every step of a test browser is slow
            page.click("button", "STOP", in_model="stop")
        except (ElementClickInterceptedException, ElementNotInteractableException):  # the stream had already ended
            pass
        print(f"stream started, plot updated after {updated - started:.1f} s, STOP pressed after "
              f"{time.monotonic() - started:.1f} s")
        page.wait_text("stream ended", model="live-status")
        assert page.screenshot(tmp_path / "live.png") > MIN_VARIANCE
        recording, summary = summary_of(runs, "needle_slow", before)
        if summary["rig_reason"] not in (p.REASON_WATCHDOG, p.REASON_END) and not summary["page_silent_stop"]:
            return recording, summary
        reason = summary["page_silent_stop"] or p.REASONS[summary["rig_reason"]]
        page.wait_text(summary["page_silent_stop"] or f"reason {reason}", model="live-status")  # the page says why
        print(f"attempt {attempt}: the stream ended ({reason}) before the test pressed STOP (a loaded machine)")
    raise AssertionError(f"all {STREAM_ATTEMPTS} streams ended before STOP was pressed: too loaded to test STOP")


def open_case(page, name: str) -> None:
    page.click(".bk-tab", "Library", in_model="tabs")
    page.click(".slick-cell", name, in_model="library-table")
    page.click("button", "Open case", in_model="open-case")
    page.wait_text("Perceptual report", model="case-report")


def test_a_demo_library_case_stream_stop_and_diagnosis(page, console, tmp_path):
    runs = console[1]
    page.click(".slick-cell", "needle_slow", in_model="library-table")  # 50 s long: STOP comes well before its end
    page.wait_text("Casanova", model="library-details")  # its sources, under the table
    # its figure and its family's, drawn by the server's worker and kept in its folder
    page.wait_text("<img", model="library-figure", timeout_s=120.0)
    page.wait_text("<img", model="library-family", timeout_s=120.0)
    assert len(list((runs / "figures").glob("case_needle_slow_*.png"))) == 1
    assert len(list((runs / "figures").glob("family_needle_*.png"))) == 1
    assert page.screenshot(tmp_path / "library.png") > MIN_VARIANCE

    page.click("button", "Open case", in_model="open-case")
    page.wait_text("Perceptual report", model="case-report")
    assert re.search(r"needle_brain\.\w+_N_m\S*\s*N m", html.unescape(page.model_text("case-parameters")))
    assert page.screenshot(tmp_path / "case.png") > MIN_VARIANCE

    recording, summary = stream_and_stop(page, runs, tmp_path)
    page.wait_text("stream ended</b> (stopped)", model="live-status")
    # the rig's last STATUS: stopped by STOP, not by the watchdog
    page.wait_text("armed <b>no</b>, running <b>no</b>, reason stopped", model="live-status")
    table = pd.read_csv(recording)
    assert summary["stopped_by_user"] and summary["rig_reason"] == p.REASON_STOPPED
    # ended well before its end (the rig may have played a few held samples beyond those sent)
    assert summary["samples_received"] == len(table) < 40_000 and summary["samples_sent"] < 40_000
    print(f"the page answered {summary['page_answers']} pings, longest gap {summary['page_longest_silence_s']} s")
    assert summary["page_silent_stop"] == ""  # STOP, not the page's silence, ended it

    page.click(".bk-tab", "Recordings", in_model="tabs")
    page.click(".slick-cell", recording.name, in_model="recordings-table")
    page.click("button", "Diagnose", in_model="diagnose")
    page.wait_text("Diagnosis: verdict", timeout_s=180.0, model="diagnosis")
    assert (runs / f"diagnose_{recording.stem}.json").exists() and (runs / f"diagnose_{recording.stem}.png").exists()
    assert page.screenshot(tmp_path / "diagnosis.png") > MIN_VARIANCE


def cli_error(capsys, *argv) -> str:
    assert main(list(argv)) == 2
    return capsys.readouterr().err.strip().split(": error: ", 1)[1]


def test_bad_input_from_the_page_gets_the_cli_message(page, console, tmp_path, capsys):
    bad = tmp_path / "faulty.toml"
    bad.write_text('[case]\ntitle = "x"\ncontext = "y"\nsources = ["z"]\n[model]\nkind = "needel"\n')
    expected = cli_error(capsys, "cases", "show", str(bad)).replace(f"{tmp_path}/", "")
    page.click(".bk-tab", "Library", in_model="tabs")
    upload = page.wait(lambda: page.find("input[type=file]", in_model="upload"), "the upload field")
    upload.send_keys(str(bad))
    page.wait_text(f"error: {html.escape(expected)}", model="library-message")
    assert not (console[1] / "cases" / "faulty.toml").exists()
    assert page.screenshot(tmp_path / "bad_upload.png") > MIN_VARIANCE

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        url = f"udp://127.0.0.1:{silent.getsockname()[1]}"
        open_case(page, "needle_fast")
        set_rig_address(page, url)
        page.click("button", "Stream to the rig", in_model="stream")
        message = page.wait_text("no answer from the rig", timeout_s=30.0, model="live-status")
    line = re.search(r"error: (rig at \S+: no answer from the rig[^\n]*?key\?\))", message).group(1)
    assert url in line and "within 1 s" in line


def test_closing_the_page_stops_its_stream(console, browser):
    """A second page (a tab of the module's browser) streams, then is closed: the rig is sent STOP."""
    runs, main_tab = console[1], browser.current_window_handle
    browser.switch_to.new_window("tab")
    try:
        other = Page(browser)
        for attempt in range(1, STREAM_ATTEMPTS + 1):
            before = summaries(runs, "needle_paper_profile")
            browser.get(console[0])
            open_case(other, "needle_paper_profile")
            start_stream(other)
            browser.get("about:blank")  # the page goes away; its session is dropped
            closed = time.monotonic()
            _, summary = summary_of(runs, "needle_paper_profile", before)
            if summary["rig_reason"] != p.REASON_WATCHDOG and not summary["page_silent_stop"]:
                break
            print(f"attempt {attempt}: the stream ended before the page closed "
                  f"({summary['page_silent_stop'] or 'watchdog'}; a loaded machine)")
        print(f"stream stopped {time.monotonic() - closed:.2f} s after the page closed")
    finally:
        browser.close()
        browser.switch_to.window(main_tab)
    assert summary["stopped_by_user"] and summary["rig_reason"] == p.REASON_STOPPED
    assert not summary["page_silent_stop"] and summary["samples_received"] < 22_000


def chromium_processes(driver) -> list[int]:
    """The browser's processes: every descendant of its chromedriver (not chromedriver itself)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            pid, rest = stat.read_text().split(" (", 1)
        except OSError:  # the process ended meanwhile
            continue
        children.setdefault(int(rest.rsplit(") ", 1)[1].split()[1]), []).append(int(pid))
    found, todo = [], [driver.service.process.pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def signal_all(pids: list[int], number) -> None:
    for pid in pids:
        try:
            os.kill(pid, number)
        except ProcessLookupError:
            pass


def set_rig_address(page, url: str) -> None:
    page.click(".bk-tab", "Case", in_model="tabs")
    field = page.wait(lambda: page.find("input", in_model="rig-address"), "the rig address")
    page.wait(field.is_displayed, "the case view")
    field.clear()
    field.send_keys(url + "\n")


def test_a_page_that_goes_silent_stops_its_stream(page, console, browser, rig):
    """The whole browser is frozen (SIGSTOP: its connection stays open, nothing answers, as with a
    laptop's lid shut or the network gone): the console sends STOP once the page's silence
    passes the console's page silence (3 s), within the test rig's watchdog time (5 s)."""
    from console_rig import WATCHDOG_S

    runs = console[1]
    open_case(page, "needle_slow")  # the module's page, back in front
    set_rig_address(page, rig)  # the bad-input test left a silent address there

    def answers() -> int:
        return page.driver.execute_script("return Bokeh.documents[0].get_model_by_name('heartbeat').pong")

    for attempt in range(1, STREAM_ATTEMPTS + 1):
        before, answered = summaries(runs, "needle_slow"), answers()
        start_stream(page)
        page.wait(lambda: answers() > answered, "the page's first answer to a ping of this stream")
        frozen = chromium_processes(browser)
        signal_all(frozen, signal.SIGSTOP)
        silent_from = time.monotonic()  # system-wide: the console's STOP time is on the same clock
        try:
            _, summary = summary_of(runs, "needle_slow", before, timeout_s=60.0)
            ended_after = time.monotonic() - silent_from
        finally:
            signal_all(frozen, signal.SIGCONT)
        if summary["rig_reason"] not in (p.REASON_WATCHDOG, p.REASON_END) or summary["page_silent_stop"]:
            break
        print(f"attempt {attempt}: the stream ended ({p.REASONS[summary['rig_reason']]}) before the page froze")
    assert summary["page_silent_stop"].startswith("the page stopped answering")
    stopped_after = summary["page_silent_stop_monotonic_s"] - silent_from
    print(f"STOP sent {stopped_after:.2f} s after the browser froze ({summary['page_silent_stop']}); the stream's "
          f"summary was written {ended_after:.2f} s after it")
    assert summary["stopped_by_user"] and summary["rig_reason"] == p.REASON_STOPPED
    assert 0 < stopped_after < WATCHDOG_S
    page.wait_text("the page stopped answering", model="live-status")  # thawed, the page says why


def test_one_stream_at_a_time_and_no_key_no_stream(tmp_path):
    reference = pipeline.prepare_reference(load_case("needle_fast"))[1]
    with pytest.raises(ParameterError, match="--key-file"):
        StreamRunner(None).start(reference, "udp://127.0.0.1:9", tmp_path / "a.csv", "needle_fast", "page")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        runner = StreamRunner(KEY)
        url = f"udp://127.0.0.1:{silent.getsockname()[1]}"
        runner.start(reference, url, tmp_path / "a.csv", "needle_fast", "page")
        with pytest.raises(ParameterError, match="already running"):
            runner.start(reference, url, tmp_path / "b.csv", "needle_fast", "another page")
        runner.stop()
        runner.thread.join(timeout=10)
    assert runner.live.done and not (tmp_path / "b.csv").exists()


def test_the_runner_stops_a_stream_when_its_page_stops_answering(rig, tmp_path):
    """A page that answers keeps its stream; once its answers stop, STOP follows the silence."""
    import threading

    reference = pipeline.prepare_reference(load_case("needle_slow"))[1]
    runner, answering = StreamRunner(KEY, page_silence_s=0.5), threading.Event()
    runner.start(reference, rig, tmp_path / "run.csv", "needle_slow", "page")

    def page():
        while not answering.wait(0.05):
            runner.page_answered("page")
            runner.page_answered("another page")  # a page watching: its answers do not count

    threading.Thread(target=page, daemon=True).start()
    wait_for(lambda: runner.live.received > 1500, "1.5 s of the stream", timeout_s=60.0)
    answering.set()
    last_answer = runner.live.answered
    runner.thread.join(timeout=60)
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["page_silent_stop"].startswith("the page stopped answering")
    assert summary["page_silent_stop_monotonic_s"] - last_answer >= 0.5
    assert summary["stopped_by_user"] and summary["rig_reason"] == p.REASON_STOPPED
    assert summary["page_answers"] >= 10 and 1500 < summary["samples_received"] < 50_021


def test_listen_addresses_and_the_token_rule(capsys):
    assert parse_listen("127.0.0.1:8050") == ("127.0.0.1", 8050)
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and not is_loopback("0.0.0.0")
    for bad in ("8050", "127.0.0.1:", "127.0.0.1:70000", "host:port"):
        assert "--listen must be HOST:PORT" in cli_error(capsys, "console", "--listen", bad)
    assert (cli_error(capsys, "console", "--page-silence-s", "0.01")
            == "--page-silence-s must be 0.2 to 60 s, got 0.01 s")
    assert "udp://HOST:PORT" in cli_error(capsys, "console", "--rig", "127.0.0.1:9")


def test_beyond_loopback_the_page_needs_the_printed_token(tmp_path):
    import http.cookiejar

    port = free_port()
    process = started(["console", "--listen", f"0.0.0.0:{port}", "--out", str(tmp_path / "runs")], tmp_path,
                      "access token")
    try:
        url = f"http://127.0.0.1:{port}"
        no_redirect = urllib.request.build_opener(NoRedirect)
        with pytest.raises(urllib.error.HTTPError) as refused:
            no_redirect.open(f"{url}/", timeout=30)
        assert refused.value.code == 302 and "/login" in refused.value.headers["Location"]
        with pytest.raises(urllib.error.HTTPError) as wrong:
            no_redirect.open(f"{url}/login?token=guessed", timeout=30)
        assert wrong.value.code == 403
        token = process.first_line.split("token=")[1].split()[0]
        jar = http.cookiejar.CookieJar()
        browser = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
        with browser.open(f"{url}/login?token={token}", timeout=30) as page:
            assert page.status == 200 and b"bokeh" in page.read().lower()
    finally:
        ended(process)


class NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args):
        return None


def test_an_interactive_case_streams_its_tissue_step_and_the_live_view_gets_the_knob(tmp_path):
    """The console's runner sends the case's CONFIGURE; the live samples carry θ, ω and the depth."""
    import threading

    from bio2haptic.console.case_view import CaseView
    from bio2haptic.interactive import play
    from bio2haptic.interactive.operator import load_operator
    from bio2haptic.knob import load_knob
    from bio2haptic.loop import make_controller
    from bio2haptic.rig.simulator import UdpRig

    case = load_case("needle_interactive")
    session = play.interactive_for(case)
    plant, parameters, tables = load_knob()
    simulator = UdpRig(KEY, make_controller("hhc", parameters, tables), plant, seed=5, interactive=session,
                       operator=load_operator("hand_default"))
    stop = threading.Event()
    thread = threading.Thread(target=lambda: simulator.run(should_stop=stop.is_set), daemon=True)
    thread.start()
    try:
        view = CaseView.__new__(CaseView)  # only its choice of session, without a page
        view.case = case
        configure, mode, samples = view._interactive_session()
        assert mode == "needle" and samples == round(120.0 / session.dt_s)
        runner = StreamRunner(KEY, page_silence_s=None)
        runner.start(None, f"udp://127.0.0.1:{simulator.address[1]}", tmp_path / "run.csv", case.name, "page",
                     interactive=(configure, mode, 3000))
        runner.thread.join(timeout=120)
    finally:
        stop.set()
        thread.join()
        simulator.close()
    live = runner.live
    assert live.done and not live.error, live.error
    states = [sample[-1] for sample in live.samples]
    assert states and {"theta_rad", "omega_rad_s", "depth_m_or_volume_m3"} <= set(states[-1])
    if live.result.samples_received < 2000:  # a machine too busy to send in time let the watchdog end it early
        assert live.result.rig_reason == p.REASON_WATCHDOG
    else:
        assert max(state["theta_rad"] for state in states) > 0.1  # the operator turned the knob; the page sees it
    from bio2haptic.console.live_view import _tissue_value
    assert live.total_samples == 3000 and _tissue_value(live, live.samples[-1]) == states[-1]["force_N_or_pressure_Pa"]
