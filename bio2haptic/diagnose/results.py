"""What a diagnosis finds, as typed values: mismatch windows and candidate models."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class Window:
    """A stretch of the recording where the residual stands out of its noise."""

    t_start_s: float
    t_end_s: float
    phase: str | None  # the most common phase label inside it
    share_of_error: float  # of the residual's squared error over the whole recording
    regime: str = ""  # the most common regime labels inside it, comma-separated

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def span_text(self) -> str:
        """"START-END s" to 4 significant digits, more past 1000 s (a window at 2195.2-2195.9 s read 2195-2195)."""
        digits = max(4, int(math.log10(max(abs(self.t_start_s), abs(self.t_end_s), 1.0))) + 2)
        return f"{self.t_start_s:.{digits}g}-{self.t_end_s:.{digits}g} s"

    def with_regime(self, regime: str) -> "Window":
        return dataclasses.replace(self, regime=regime)


class Candidate(NamedTuple):
    """A library mechanism (or a pair) fitted on top of the nominal model, and how it fares."""

    model: object  # engine.Model
    evidence_nats: float  # log-likelihood gain over the nominal refit on held-out data
    accepted: bool  # whether it clearly wins on held-out data
    reason: str = ""  # in words: why it is not accepted, or whether the verdict names it
