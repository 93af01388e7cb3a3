"""What several commands of the command line share: the rig key, and the actuator check."""

from __future__ import annotations

import argparse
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


def check_actuator(name_or_path: str) -> None:
    """Refuse an unknown actuator parameter set or a bad file before any work."""
    from .actuator.parameters import load_actuator_mechanisms, load_actuator_parameters

    load_actuator_parameters(name_or_path)
    load_actuator_mechanisms(name_or_path)
