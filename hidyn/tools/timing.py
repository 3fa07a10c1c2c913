"""Per-cycle timing statistics for benchmarks (medians and tails, never asserted in tests)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TimingStats:
    """Distribution of per-call wall times [s]."""

    label: str
    samples: int
    median: float
    p99: float
    max: float
    mean: float

    @classmethod
    def from_samples(cls, label: str, samples_s: Sequence[float]) -> TimingStats:
        arr = np.asarray(samples_s, dtype=float)
        return cls(label, arr.size, float(np.median(arr)), float(np.percentile(arr, 99)),
                   float(arr.max()), float(arr.mean()))

    def row(self) -> str:
        """A fixed-width table row in microseconds."""
        return (f"{self.label:<38} {self.samples:>7d} {self.median * 1e6:>10.1f} "
                f"{self.p99 * 1e6:>10.1f} {self.max * 1e6:>10.1f}")

    def as_dict(self) -> dict:
        return {"median_us": self.median * 1e6, "p99_us": self.p99 * 1e6,
                "max_us": self.max * 1e6, "mean_us": self.mean * 1e6, "samples": self.samples}


HEADER = f"{'what':<38} {'samples':>7} {'median us':>10} {'p99 us':>10} {'max us':>10}"


def time_calls(fn: Callable[[object], object], inputs: Sequence[object], warmup: int = 20) -> list[float]:
    """Wall time [s] of ``fn(x)`` for each x of inputs, after ``warmup`` untimed calls."""
    for x in inputs[:warmup]:
        fn(x)
    out = []
    clock = time.perf_counter
    for x in inputs:
        t0 = clock()
        fn(x)
        out.append(clock() - t0)
    return out
