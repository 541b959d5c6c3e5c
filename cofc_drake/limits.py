"""Sizes refused at once rather than after hours or with a MemoryError.

Two kinds of limit:

- **memory**: a size whose arrays cannot fit in the memory this process can still get
  (`available_memory`: the system's available memory, or a container's limit when that
  is lower), checked from an estimate made before anything is allocated;
- **work**: a count of whole solves or runs (random starts, pulses per run, timed steps,
  sweep runs) far beyond any use the project knows, each of which would otherwise run
  for days.

Either is a `SizeLimitError` (a ValueError) naming the value and the limit. Setting the
environment variable ``COFC_DRAKE_NO_LIMITS=1`` lifts both for a user who means it.
"""

from __future__ import annotations

import os
import pathlib

OVERRIDE_ENV = "COFC_DRAKE_NO_LIMITS"
"""Environment variable that, set to 1, turns every limit of this module off."""

SOLVE_BYTES_PER_KNOT = 100
"""Bytes a solve holds per knot and per (n + m)^2, n states and m inputs (measured with
tracemalloc: 2.2 kB per knot on the variable-stiffness joint, n + m = 5, the default
multi-start solve with its linearisations, value functions and candidates;
tests/test_limits.py checks it)."""

PLAN_BYTES_PER_KNOT = 80
"""Bytes a plan and the runs that follow it hold per knot and per (n + m)^2 (a `Solution`'s
x, u, H, K, g, R, r, held by the controllers and logged by a run, with a margin)."""

WORK_LIMITS = {"random_starts": 1000, "count": 10_000, "steps": 100_000, "runs": 1_000_000}
"""The largest counts accepted by name: random starts (each a whole solve), pulses per run,
updates timed per point of Table I, and runs of a sweep."""


class SizeLimitError(ValueError):
    """A size this machine cannot hold, or a count of whole solves beyond any known use."""


def limits_lifted() -> bool:
    return os.environ.get(OVERRIDE_ENV, "") == "1"


def available_memory() -> int:
    """Bytes this process can still allocate: the system's MemAvailable, or less if a
    container (cgroup v2) limits it."""
    available = None
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
    except OSError:
        pass
    if available is None:
        available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    try:
        limit = pathlib.Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(pathlib.Path("/sys/fs/cgroup/memory.current").read_text())
        if limit != "max":
            available = min(available, int(limit) - used)
    except (OSError, ValueError):
        pass
    return int(available)


def require_memory(name: str, value, needed_bytes: float, *, what: str) -> None:
    """SizeLimitError naming `name`=`value` when `needed_bytes` (the estimate for `what`)
    exceed `available_memory`."""
    if limits_lifted():
        return
    available = available_memory()
    if needed_bytes > available:
        raise SizeLimitError(
            f"{name}={value!r} needs about {_size(needed_bytes)} for {what}, and this machine has "
            f"{_size(available)} available; choose a smaller {name}, or set {OVERRIDE_ENV}=1 to try anyway")


def require_work(name: str, value) -> None:
    """SizeLimitError naming `name`=`value` when it exceeds ``WORK_LIMITS[name]``."""
    limit = WORK_LIMITS[name]
    if not limits_lifted() and value > limit:
        raise SizeLimitError(f"{name}={value!r} exceeds the limit of {limit:,}; set {OVERRIDE_ENV}=1 "
                             "if you mean it")


def solve_bytes(num_knots: int, num_states: int, num_inputs: int) -> float:
    """Estimated bytes of a solve over `num_knots` knots (`SOLVE_BYTES_PER_KNOT`)."""
    return float(SOLVE_BYTES_PER_KNOT) * num_knots * (num_states + num_inputs) ** 2


def plan_bytes(num_knots: int, num_states: int, num_inputs: int) -> float:
    """Estimated bytes of a plan over `num_knots` knots and its runs (`PLAN_BYTES_PER_KNOT`)."""
    return float(PLAN_BYTES_PER_KNOT) * num_knots * (num_states + num_inputs) ** 2


def _size(count: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if count >= scale:
            return f"{count / scale:.1f} {unit}"
    return f"{count / 2**10:.0f} KiB"
