"""The analytic law (24) of the variable-stiffness joint, optimal for alpha -> infinity."""

from __future__ import annotations

from cofc_drake.box_qp import QPStatus
from cofc_drake.controllers.base import SampledController


class AnalyticStiffnessLaw(SampledController):
    """u = u_max if q qdot > 0 (moving away from q = 0: stiffen), else u_min (eq. (24)).

    We read the flattened "x1 xdot2" of (24) as q * qdot.
    Non-finite state input gives u_min with fallback = 1.

    Args:
        u_min, u_max: The actuator bounds (default [0, 1]).
        time_step: Control period [s].

    .. pydrake_system::

        name: AnalyticStiffnessLaw
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, *, time_step: float, u_min: float = 0.0, u_max: float = 1.0):
        super().__init__(num_states=4, u_min=[u_min], u_max=[u_max], time_step=time_step)

    def _control(self, context, state, t, x):
        moving_away = x[0] * x[1] > 0.0
        return (self._u_max if moving_away else self._u_min).copy(), QPStatus.SOLVED
