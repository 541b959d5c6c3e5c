"""The analytic law (24) of the variable-stiffness joint, optimal for alpha -> infinity."""

from __future__ import annotations

import numpy as np

from cofc_drake.controllers.base import Decision, Policy, PolicyController
from cofc_drake.qp.box_qp import QPStatus


class AnalyticStiffnessPolicy(Policy):
    """u = u_max if q qdot > 0 (moving away from q = 0: stiffen), else u_min (eq. (24)).

    We read the flattened "x1 xdot2" of (24) as q * qdot. It has no plan: it runs for
    ever (one knot, held), and its fallback is u_min.
    """

    def __init__(self, *, time_step: float, u_min: float = 0.0, u_max: float = 1.0):
        super().__init__(num_states=4, u_min=[u_min], u_max=[u_max], time_step=time_step, num_knots=1)

    def control(self, k, x, memory):
        moving_away = np.sign(x[0]) * np.sign(x[1]) > 0.0  # q qdot > 0, without overflow
        return Decision(np.array(self.u_max if moving_away else self.u_min), QPStatus.SOLVED)


class AnalyticStiffnessLaw(PolicyController):
    """The analytic law (24) as a controller (`AnalyticStiffnessPolicy`).

    Non-finite state input gives u_min with fallback = 1.

    Args:
        time_step: Control period [s].
        u_min, u_max: The actuator bounds (default [0, 1]).
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: AnalyticStiffnessLaw
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, *, time_step: float, u_min: float = 0.0, u_max: float = 1.0,
                 mode: str = "deterministic", budget: float | None = None):
        super().__init__(AnalyticStiffnessPolicy(time_step=time_step, u_min=u_min, u_max=u_max),
                         mode=mode, budget=budget)
