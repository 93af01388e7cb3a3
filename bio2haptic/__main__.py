"""``python -m bio2haptic`` and the ``bio2haptic`` command.

The signal handlers go in before the heavy libraries load, so Ctrl-C or SIGTERM during
start-up also ends with one line and exit code 130 / 143 instead of a traceback.
"""

import sys

from bio2haptic import interrupts


def main() -> int:
    """Load the command line and run it; exit code as :func:`bio2haptic.cli.main`."""
    try:
        with interrupts.handled():  # also around run(): no moment without the handlers
            from bio2haptic.cli import main as run
            return run()
    except interrupts.Interrupted as interruption:
        print(f"bio2haptic: interrupted by {interruption.name} while starting", file=sys.stderr)
        return interruption.exit_code


if __name__ == "__main__":
    sys.exit(main())
