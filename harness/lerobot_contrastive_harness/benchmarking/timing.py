"""Interleaved timing of several variants and the quantiles the benchmarks report."""

import statistics
import time
from collections.abc import Callable


def interleaved_seconds(fns: dict[str, Callable[[], object]], rounds: int, block: int, warmup: int) -> dict:
    """Seconds per call of each function, measured round-robin: `rounds` x (`block` calls of each in turn).

    Interleaving spreads background load evenly over the variants, so their ratios stay comparable.
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(block):
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
    return times


def quantiles(values: list[float]) -> dict[str, float]:
    """Median, p10 and p90 of `values`."""
    deciles = statistics.quantiles(values, n=10, method="inclusive") if len(values) > 1 else [values[0]] * 9
    return {"median": statistics.median(values), "p10": deciles[0], "p90": deciles[-1]}
