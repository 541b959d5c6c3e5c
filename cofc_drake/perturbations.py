"""Perturbations: square pulses as a TrajectorySource over a zero-order hold, and a
perturbation input for plants that have none."""

import dataclasses
import sys

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem_, System
from pydrake.systems.primitives import TrajectorySource
from pydrake.systems.scalar_conversion import TemplateSystem
from pydrake.trajectories import PiecewisePolynomial

from cofc_drake._validation import as_vector, check_field_types
from cofc_drake.dynamics.discrete import control_input_port
from cofc_drake.limits import require_work


@dataclasses.dataclass
class Pulse:
    """A square pulse of value `amplitude` on [start, stop) [s].

    A plain dataclass (lists, not tuples) so that scenarios load and save it with
    Drake's ``yaml_load_typed`` / ``yaml_dump_typed``.
    """

    start: float = 0.0
    stop: float = 0.0
    amplitude: list[float] = dataclasses.field(default_factory=list)

    def __post_init__(self):
        check_field_types(self)


@dataclasses.dataclass
class PulseDistribution:
    """Pulses drawn per run of a sweep: `count` pulses, each with a uniform start in
    `start` [s], a uniform duration in `duration` [s] and a uniform amplitude in
    `amplitude` (per input of the perturbation port), times `scale` per input.

    Attributes:
        count: Pulses per run.
        start, duration, amplitude: [low, high] of each uniform draw.
        scale: Per-input factor on the drawn amplitude (empty: 1 for every input).
    """

    count: int = 2
    start: list[float] = dataclasses.field(default_factory=lambda: [0.5, 8.0])
    duration: list[float] = dataclasses.field(default_factory=lambda: [0.2, 0.6])
    amplitude: list[float] = dataclasses.field(default_factory=lambda: [-0.2, 0.2])
    scale: list[float] = dataclasses.field(default_factory=list)

    def __post_init__(self):
        check_field_types(self)
        if int(self.count) != self.count or self.count < 0:
            raise ValueError(f"count must be an integer >= 0, got count={self.count!r}")
        require_work("count", self.count)
        for name in ("start", "duration", "amplitude"):
            low_high = np.asarray(getattr(self, name), dtype=float)
            if low_high.shape != (2,) or not np.all(np.isfinite(low_high)) or low_high[0] > low_high[1]:
                raise ValueError(f"{name} must be [low, high] with low <= high, "
                                 f"got {name}={getattr(self, name)!r}")

    def draw(self, rng: np.random.Generator, size: int) -> list[Pulse]:
        """`count` pulses for a perturbation port of `size` inputs."""
        scale = np.ones(size) if len(self.scale) == 0 else np.asarray(self.scale, dtype=float)
        if scale.shape != (size,):
            raise ValueError(f"scale must have {size} entries, got scale={list(self.scale)!r}")
        pulses = []
        for _ in range(self.count):
            start = float(rng.uniform(*self.start))
            amplitude = scale * rng.uniform(*self.amplitude, size)
            pulses.append(Pulse(start, start + float(rng.uniform(*self.duration)),
                                [float(a) for a in amplitude]))
        return pulses


def pulse_trajectory(pulses, size: int) -> PiecewisePolynomial:
    """A zero-order-hold trajectory that is the sum of `pulses` and zero elsewhere.

    Args:
        pulses: Iterable of `Pulse` (or (start, stop, amplitude) tuples).
        size: Dimension of the signal; a scalar amplitude is broadcast.

    Raises:
        ValueError: for stop <= start, a negative start, or a wrong amplitude size.
    """
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"size must be an integer >= 1, got size={size!r}")
    pulses = [p if isinstance(p, Pulse) else Pulse(*p) for p in pulses]
    for p in pulses:
        if not (np.isfinite(p.start) and np.isfinite(p.stop)) or p.start < 0 or p.stop <= p.start:
            raise ValueError(f"pulse needs 0 <= start < stop, got start={p.start!r}, stop={p.stop!r}")
    breaks = sorted({0.0, *(float(p.start) for p in pulses), *(float(p.stop) for p in pulses)})
    breaks.append(breaks[-1] + 1.0)
    values = np.zeros((size, len(breaks)))
    for p in pulses:
        amplitude = as_vector("amplitude", p.amplitude)
        if amplitude.size not in (1, size):
            raise ValueError(f"pulse amplitude={list(p.amplitude)!r} has {amplitude.size} entries, "
                             f"the perturbation port {size}")
        amplitude = np.broadcast_to(amplitude, (size,))
        for j, t in enumerate(breaks):
            if p.start <= t < p.stop:
                values[:, j] += amplitude
    return PiecewisePolynomial.ZeroOrderHold(breaks, values)


def make_pulse_source(pulses, size: int) -> TrajectorySource:
    """A TrajectorySource emitting `pulse_trajectory(pulses, size)` (zero after the last pulse)."""
    return TrajectorySource(pulse_trajectory(pulses, size))


@TemplateSystem.define("PerturbedActuation_", scope=sys.modules[__name__])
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
                with np.errstate(invalid="ignore"):  # numpy's object loop over Expressions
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
            `cofc_drake.dynamics.discrete.control_input_port`).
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
