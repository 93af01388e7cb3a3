"""What several commands of the command line share: the rig key, the actuator check, a time window."""

from __future__ import annotations

import argparse
import re
import sys
import warnings


def load_key(args: argparse.Namespace) -> bytes:
    """The rig key; a weak key's warning as one line on stderr."""
    from .rig import protocol

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", protocol.LowEntropyKeyWarning)
        key = protocol.load_key(args.key_file)
    for warning in caught:
        print(f"bio2haptic {args.command}: warning: {warning.message}", file=sys.stderr)
    return key


def check_seed(seed: int) -> None:
    """A noise seed must be a non-negative integer (numpy's generators take no other)."""
    if seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed}")


def check_actuator(name_or_path: str) -> None:
    """Refuse an unknown actuator parameter set or a bad file before any work."""
    from .actuator.parameters import load_actuator_mechanisms, load_actuator_parameters

    load_actuator_parameters(name_or_path)
    load_actuator_mechanisms(name_or_path)


def time_window(text: str) -> tuple[float, float]:
    """``START:END`` [s] as two floats (an argparse type; ``read_recording`` checks their range)."""
    try:
        start, end = (float(part) for part in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:END in seconds, e.g. 60:660; got {text!r}") from None
    return start, end


NEGATIVE_START = re.compile(r"-\.?\d")  # "-5:10", "-.5:3": a time, not an option


def joined_negative_windows(argv: list[str]) -> list[str]:
    """``--window -5:10`` as ``--window=-5:10``: argparse takes a value starting with '-' for an option.

    A recording's time may start before zero (a trigger at t = 0); without this the window
    ``-5:10`` was refused as "expected one argument".
    """
    joined, previous = [], None
    for argument in argv:
        if previous == "--window" and NEGATIVE_START.match(argument):
            joined[-1] = f"--window={argument}"
        else:
            joined.append(argument)
        previous = argument
    return joined
