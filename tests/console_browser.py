"""Headless Chromium (the system's package) driven by Selenium, for the console's page tests.

Bokeh draws its widgets inside shadow roots, so elements are found by a small script that
walks them, from the view of one named model (``in_model``: a few elements, cheap on a
loaded machine) or from the document; the clicks and key presses themselves are
Selenium's, as a user's would be.
"""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

CHROMIUM = next((path for path in map(shutil.which, ("chromium", "chromium-browser")) if path), None)
CHROMEDRIVER = shutil.which("chromedriver")

WALK = """
function* walk(root) {
  for (const el of root.querySelectorAll('*')) { yield el; if (el.shadowRoot) yield* walk(el.shadowRoot); }
}
"""
FIND = WALK + """
const [selector, text, name] = arguments;
let root = document;
if (name !== null) {  // only inside the view of the model called name
  const model = window.Bokeh && Bokeh.documents.length ? Bokeh.documents[0].get_model_by_name(name) : null;
  const view = model ? Bokeh.index.find_one(model) : null;
  if (!view) return null;
  root = view.el.shadowRoot || view.el;
}
for (const el of walk(root)) {
  if (el.matches(selector) && (text === null || el.textContent.trim() === text)) return el;
}
return null;
"""
TEXT = WALK + """
const parts = [];
for (const el of walk(document)) {
  if (el.shadowRoot) for (const node of el.shadowRoot.childNodes)
    if (!['STYLE', 'LINK', 'SCRIPT'].includes(node.nodeName)) parts.push(node.textContent || '');
}
return parts.join(' ');
"""


def chromium():
    """A headless Chromium, or a skip saying what is missing."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install '.[test]')")
    if CHROMIUM is None or CHROMEDRIVER is None:
        pytest.skip("headless Chromium is not installed (apt-get install chromium chromium-driver)")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # Without the back-forward cache: Chromium 156 keeps a page it navigates away from frozen in
    # it, websocket open, so the console sees a silent page (stopped by the heartbeat after 3 s)
    # where the tests mean a page that went away (its session dropped, stopped at once)
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1200,1200", "--disable-features=BackForwardCache"):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_script_timeout(120)  # walking the page's shadow roots is slow on a loaded machine
    return driver


class Page:
    def __init__(self, driver, timeout_s: float = 60.0):
        self.driver, self.timeout_s = driver, timeout_s

    def find(self, selector: str, text: str | None = None, in_model: str | None = None):
        return self.driver.execute_script(FIND, selector, text, in_model)

    def text(self) -> str:
        return self.driver.execute_script(TEXT)

    def wait(self, condition, what: str, timeout_s: float | None = None):
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while time.monotonic() < deadline:
            value = condition()
            if value:
                return value
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; the page says: {self.text()[-1500:]}")

    def wait_text(self, fragment: str, timeout_s: float | None = None, model: str | None = None) -> str:
        """Wait for the page to show ``fragment``: anywhere, or in the Div named ``model`` (cheaper to poll)."""
        def shown():
            text = self.text() if model is None else self.model_text(model)
            return fragment in text and text
        return self.wait(shown, repr(fragment), timeout_s)

    def model_text(self, name: str) -> str:
        """The text the page's Div ``name`` holds (as the browser received it from the server)."""
        return self.driver.execute_script(
            "if (!window.Bokeh || !Bokeh.documents.length) return '';"
            "const m = Bokeh.documents[0].get_model_by_name(arguments[0]); return m ? m.text : '';", name)

    def click(self, selector: str, text: str | None = None, in_model: str | None = None) -> None:
        """Click the element; found again if the page redrew or moved it between finding and clicking.

        A click another element would take (the page's layout still settling) is tried again
        up to five times, then raised as Selenium raised it.
        """
        from selenium.common.exceptions import ElementClickInterceptedException, StaleElementReferenceException

        for attempt in range(5):
            element = self.wait(lambda: self.find(selector, text, in_model), f"{selector} {text!r}")
            try:
                self.driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", element)
                element.click()
                return
            except StaleElementReferenceException:
                time.sleep(0.2)
            except ElementClickInterceptedException:
                if attempt == 4:
                    raise
                time.sleep(0.2)
        raise AssertionError(f"{selector} {text!r} was redrawn at every click")

    def source_length(self, name: str) -> int:
        return self.driver.execute_script(
            "if (!window.Bokeh || !Bokeh.documents.length) return 0;"
            "const m = Bokeh.documents[0].get_model_by_name(arguments[0]); return m ? m.get_length() || 0 : 0;", name)

    def screenshot(self, path) -> float:
        """Save a screenshot; returns its pixel variance (0 for a blank page)."""
        from matplotlib.image import imread

        self.driver.save_screenshot(str(path))
        return float(np.var(imread(path)[..., :3]))
