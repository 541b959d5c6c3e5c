"""Perturbation sources: square pulses as a TrajectorySource over a zero-order hold."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from cofc_drake._validation import as_vector


@dataclasses.dataclass(frozen=True)
class Pulse:
    """A square pulse of value `amplitude` on [start, stop) [s]."""

    start: float
    stop: float
    amplitude: tuple[float, ...]


def pulse_trajectory(pulses, size: int) -> PiecewisePolynomial:
    """A zero-order-hold trajectory that is the sum of `pulses` and zero elsewhere.

    Args:
        pulses: Iterable of `Pulse` (or (start, stop, amplitude) tuples).
        size: Dimension of the signal; a scalar amplitude is broadcast.

    Raises:
        ValueError: for stop <= start, a negative start, or a wrong amplitude size.
    """
    pulses = [p if isinstance(p, Pulse) else Pulse(*p) for p in pulses]
    for p in pulses:
        if not (np.isfinite(p.start) and np.isfinite(p.stop)) or p.start < 0 or p.stop <= p.start:
            raise ValueError(f"pulse needs 0 <= start < stop, got start={p.start!r}, stop={p.stop!r}")
    breaks = sorted({0.0, *(float(p.start) for p in pulses), *(float(p.stop) for p in pulses)})
    breaks.append(breaks[-1] + 1.0)
    values = np.zeros((size, len(breaks)))
    for p in pulses:
        amplitude = np.broadcast_to(as_vector("amplitude", p.amplitude), (size,))
        for j, t in enumerate(breaks):
            if p.start <= t < p.stop:
                values[:, j] += amplitude
    return PiecewisePolynomial.ZeroOrderHold(breaks, values)


def make_pulse_source(pulses, size: int) -> TrajectorySource:
    """A TrajectorySource emitting `pulse_trajectory(pulses, size)` (zero after the last pulse)."""
    return TrajectorySource(pulse_trajectory(pulses, size))
