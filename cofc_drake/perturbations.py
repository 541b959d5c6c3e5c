"""Perturbations: square pulses as a TrajectorySource over a zero-order hold, and a
perturbation input for plants that have none."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem_, System
from pydrake.systems.primitives import TrajectorySource
from pydrake.systems.scalar_conversion import TemplateSystem
from pydrake.trajectories import PiecewisePolynomial

from cofc_drake._validation import as_vector
from cofc_drake.dynamics import control_input_port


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


@TemplateSystem.define("PerturbedActuation_")
def PerturbedActuation_(T):
    class Impl(LeafSystem_[T]):
        """Adds a perturbation to an actuation signal: u_applied = actuation + perturbation.

        The perturbation input is optional and reads as zero when unconnected, so
        the system stands in front of a plant's actuation port without changing the
        plant's behaviour until something is wired to it. Supports float,
        AutoDiffXd and Expression scalars (the solver differentiates through it).

        .. pydrake_system::

            name: PerturbedActuation
            input_ports:
            - actuation
            - perturbation (optional, zero when unconnected)
            output_ports:
            - applied_actuation
        """

        def _construct(self, size: int = 1, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._size = int(size)
            self._actuation = self.DeclareVectorInputPort("actuation", self._size)
            self._perturbation = self.DeclareVectorInputPort("perturbation", self._size)
            self.DeclareVectorOutputPort("applied_actuation", self._size, self._calc_applied)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._size, converter)

        def _calc_applied(self, context, output):
            value = self._actuation.Eval(context)
            if self._perturbation.HasValue(context):
                value = value + self._perturbation.Eval(context)
            output.SetFromVector(value)

    return Impl


PerturbedActuation = PerturbedActuation_[None]
"""The float instantiation of PerturbedActuation_."""


def add_perturbation_input(plant: System, *, input_port=None) -> Diagram:
    """`plant` with a perturbation added in front of its actuation input, as one Diagram.

    For a plant that has no perturbation input of its own (Drake's `PendulumPlant`,
    say). The diagram's inputs are ``actuation`` and ``perturbation`` (optional,
    zero when unconnected), both of the actuation port's size; its outputs are the
    plant's, under the same names. Usable as an `OptimalControlProblem` system with
    ``input_port="actuation"``.

    Args:
        plant: A float System with continuous state.
        input_port: The actuation input (name or port); optional when the plant has
            exactly one vector input.

    Raises:
        ValueError: when the actuation port cannot be determined (see
            `cofc_drake.dynamics.control_input_port`).
    """
    port = control_input_port(plant, input_port)
    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    adder = builder.AddNamedSystem("perturbed_actuation", PerturbedActuation(port.size()))
    builder.Connect(adder.GetOutputPort("applied_actuation"), port)
    builder.ExportInput(adder.GetInputPort("actuation"), "actuation")
    builder.ExportInput(adder.GetInputPort("perturbation"), "perturbation")
    for i in range(plant.num_output_ports()):
        output = plant.get_output_port(i)
        builder.ExportOutput(output, output.get_name())
    diagram = builder.Build()
    diagram.set_name(f"{plant.get_name() or type(plant).__name__}_with_perturbation")
    return diagram
