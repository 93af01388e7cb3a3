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
def page(console):
    driver = chromium()
    driver.get(console[0])
    yield Page(driver)
    driver.quit()


def wait_for(condition, what: str, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def summary_of(runs: Path, case: str, count: int = 1, timeout_s: float = 30.0) -> tuple[Path, dict]:
    """The newest recording of ``case`` and its summary, once ``count`` streams of it ended."""
    wait_for(lambda: len(list(runs.glob(f"{case}_*.json"))) >= count, f"the summary of the {case} stream", timeout_s)
    summary = max(runs.glob(f"{case}_*.json"))  # named by their start time
    return summary.with_suffix(".csv"), json.loads(summary.read_text())


def stream_and_stop(page, runs: Path, tmp_path: Path) -> tuple[Path, dict]:
    """Stream the open case (needle_slow), watch the live plot grow, press STOP; the recording and summary.

    On a loaded machine the browser can be slow enough that the 50 s stream ends before the
    test presses STOP (the page then says how it ended): another stream is started.
    """
    from selenium.common.exceptions import ElementClickInterceptedException, ElementNotInteractableException

    for attempt in range(1, STREAM_ATTEMPTS + 1):
        page.click(".bk-tab", "Case")
        page.click("button", "Stream to the rig")
        page.wait(lambda: re.search("running <b>yes|stream ended", page.model_text("live-status")),
                  "the rig to run the stream")
        first = page.wait(lambda: page.source_length("live-telemetry"), "the live plot's first points")
        page.wait(lambda: page.source_length("live-telemetry") > first
                  or "stream ended" in page.model_text("live-status"), "the live plot to update")
        try:  # at once: on a loaded machine every step of a test browser is slow
            page.click("button", "STOP")
        except (ElementClickInterceptedException, ElementNotInteractableException):  # the stream had already ended
            pass
        page.wait_text("stream ended", model="live-status")
        assert page.screenshot(tmp_path / "live.png") > MIN_VARIANCE
        recording, summary = summary_of(runs, "needle_slow", attempt)
        if summary["rig_reason"] not in (p.REASON_WATCHDOG, p.REASON_END):
            return recording, summary
        reason = p.REASONS[summary["rig_reason"]]
        page.wait_text(f"reason {reason}", model="live-status")  # the page says how it ended
        print(f"attempt {attempt}: the stream ended ({reason}) before the test pressed STOP (a loaded machine)")
    raise AssertionError(f"all {STREAM_ATTEMPTS} streams ended before STOP was pressed: too loaded to test STOP")


def test_a_demo_library_case_stream_stop_and_diagnosis(page, console, tmp_path):
    runs = console[1]
    page.wait_text("Case library")
    page.wait_text("needle_paper_profile")
    assert page.screenshot(tmp_path / "library.png") > MIN_VARIANCE

    page.click(".slick-cell", "needle_slow")  # 50 s long: STOP comes well before its end
    page.wait_text("Casanova")  # its sources, under the table
    page.click("button", "Open case")
    page.wait_text("Perceptual report")
    assert re.search(r"needle_brain\.\w+_N_m\S*\s*N m", page.text())  # parameters with their units
    assert page.screenshot(tmp_path / "case.png") > MIN_VARIANCE

    recording, summary = stream_and_stop(page, runs, tmp_path)
    page.wait_text("stream ended</b> (stopped)", model="live-status")
    # the rig's last STATUS: stopped by STOP, not by the watchdog
    page.wait_text("armed <b>no</b>, running <b>no</b>, reason stopped", model="live-status")
    table = pd.read_csv(recording)
    assert summary["stopped_by_user"] and summary["rig_reason"] == p.REASON_STOPPED
    assert summary["samples_received"] == len(table) < summary["samples_sent"] < 50_021  # ended before its end

    page.click(".bk-tab", "Recordings")
    page.click(".slick-cell", recording.name)
    page.click("button", "Diagnose")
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
    page.click(".bk-tab", "Library")
    upload = page.wait(lambda: page.find("input[type=file]"), "the upload field")
    upload.send_keys(str(bad))
    page.wait_text(f"error: {html.escape(expected)}", model="library-message")
    assert not (console[1] / "cases" / "faulty.toml").exists()
    assert page.screenshot(tmp_path / "bad_upload.png") > MIN_VARIANCE

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        url = f"udp://127.0.0.1:{silent.getsockname()[1]}"
        page.click(".slick-cell", "needle_fast")
        page.click("button", "Open case")
        page.wait_text("Fast insertion")
        page.wait_text("Perceptual report")
        page.click(".bk-tab", "Case")
        field = page.find("input[placeholder=\"udp://HOST:PORT\"]")  # the rig address
        page.wait(field.is_displayed, "the case view")
        field.clear()
        field.send_keys(url + "\n")
        page.click("button", "Stream to the rig")
        message = page.wait_text("no answer from the rig", timeout_s=30.0, model="live-status")
    line = re.search(r"error: (rig at \S+: no answer from the rig[^\n]*?key\?\))", message).group(1)
    assert url in line and "within 1 s" in line


def test_closing_the_page_stops_its_stream(console, tmp_path):
    driver = chromium()
    try:
        other = Page(driver)
        for attempt in range(1, STREAM_ATTEMPTS + 1):
            driver.get(console[0])
            other.click(".slick-cell", "needle_paper_profile")
            other.click("button", "Open case")
            other.wait_text("Perceptual report")
            other.click("button", "Stream to the rig")
            other.wait(lambda: re.search("running <b>yes|stream ended", other.model_text("live-status")),
                       "the rig to run the stream")
            driver.get("about:blank")  # the page goes away; its session is dropped
            closed = time.monotonic()
            _, summary = summary_of(console[1], "needle_paper_profile", attempt)
            if summary["rig_reason"] != p.REASON_WATCHDOG:
                break
        print(f"stream stopped {time.monotonic() - closed:.2f} s after the page closed")
    finally:
        driver.quit()
    assert summary["stopped_by_user"] and summary["rig_reason"] == p.REASON_STOPPED
    assert summary["samples_received"] < 22_000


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


def test_listen_addresses_and_the_token_rule(capsys):
    assert parse_listen("127.0.0.1:8050") == ("127.0.0.1", 8050)
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and not is_loopback("0.0.0.0")
    for bad in ("8050", "127.0.0.1:", "127.0.0.1:70000", "host:port"):
        assert "--listen must be HOST:PORT" in cli_error(capsys, "console", "--listen", bad)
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
