"""Regenerate the screenshots of docs/console.md from the console's browser tests.

    python docs/screenshots.py          # from the checkout; needs the test extra and Chromium

Runs the page tests of tests/test_console.py (headless Chromium against a simulated rig)
with their tmp folder kept, then writes each view's screenshot to docs/console/NAME.png,
reduced to a 256-colour palette (a page of text and plots loses nothing visible) so each
stays well under 200 kB. The tests' own checks apply: a blank screenshot fails them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "console"
VIEWS = ("library", "case", "live", "diagnosis", "bad_upload")
LIMIT_BYTES = 200_000


def optimised(source: Path, target: Path) -> int:
    """``source`` as a 256-colour PNG at ``target``; its size in bytes."""
    from PIL import Image

    with Image.open(source) as image:
        image.convert("RGB").quantize(colors=256).save(target, optimize=True)
    return target.stat().st_size


def main() -> int:
    with tempfile.TemporaryDirectory() as scratch:
        run = subprocess.run([sys.executable, "-m", "pytest", "tests/test_console.py", "-q", "-k",
                              "demo or bad_input", f"--basetemp={scratch}"], cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        if run.returncode != 0:
            print("the browser tests failed: no screenshots written", file=sys.stderr)
            return 1
        OUT.mkdir(exist_ok=True)
        for view in VIEWS:
            found = sorted(Path(scratch).rglob(f"{view}.png"))
            if not found:
                print(f"no {view}.png was saved by the tests", file=sys.stderr)
                return 1
            size = optimised(found[-1], OUT / f"{view}.png")
            print(f"{OUT / f'{view}.png'}: {size / 1e3:.0f} kB" + ("  (over 200 kB)" if size > LIMIT_BYTES else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
