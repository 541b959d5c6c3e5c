"""Controllers as Drake systems: ports ``estimated_state`` -> ``actuation``, ``status``.

Each law is a `Policy` (its math, with its per-run memory handed back, never kept) and
a controller system that is that policy in one `PolicyController`; `make_controller`
builds any of them by name from an offline plan.
"""

from cofc_drake.controllers.analytic import AnalyticStiffnessLaw, AnalyticStiffnessPolicy
from cofc_drake.controllers.base import (
    STATUS_FIELDS,
    Decision,
    Policy,
    PolicyController,
    Preparation,
    SchedulePolicy,
    Status,
    status_columns,
)
from cofc_drake.controllers.offline import (
    ConstrainedFeedbackController,
    ConstrainedFeedbackPolicy,
    FeedforwardController,
    FeedforwardPolicy,
    GatedLinearFeedbackController,
    GatedLinearFeedbackPolicy,
    SaturatedLinearFeedbackController,
    SaturatedLinearFeedbackPolicy,
)
from cofc_drake.controllers.registry import (
    CONTROLLERS,
    ControllerOptions,
    FeedbackPlan,
    make_controller,
    make_plan,
)
from cofc_drake.controllers.riccati import (
    RiccatiCoefficients,
    RiccatiConstrainedFeedbackController,
    lqr_gains,
    riccati_coefficients,
)
from cofc_drake.controllers.rti import (
    RealTimeIterationController,
    RealTimeIterationPolicy,
    ScheduledRealTimeIterationController,
)
from cofc_drake.controllers.state_bounds import OneStepStateBounds
from cofc_drake.controllers.updated import (
    ScheduledUpdatedController,
    UpdatedConstrainedFeedbackController,
    UpdatedConstrainedFeedbackPolicy,
)

__all__ = [
    "AnalyticStiffnessLaw",
    "AnalyticStiffnessPolicy",
    "CONTROLLERS",
    "ConstrainedFeedbackController",
    "ConstrainedFeedbackPolicy",
    "ControllerOptions",
    "Decision",
    "FeedbackPlan",
    "FeedforwardController",
    "FeedforwardPolicy",
    "GatedLinearFeedbackController",
    "GatedLinearFeedbackPolicy",
    "OneStepStateBounds",
    "Policy",
    "PolicyController",
    "Preparation",
    "RealTimeIterationController",
    "RealTimeIterationPolicy",
    "RiccatiCoefficients",
    "RiccatiConstrainedFeedbackController",
    "STATUS_FIELDS",
    "SaturatedLinearFeedbackController",
    "SaturatedLinearFeedbackPolicy",
    "SchedulePolicy",
    "ScheduledRealTimeIterationController",
    "ScheduledUpdatedController",
    "Status",
    "UpdatedConstrainedFeedbackController",
    "UpdatedConstrainedFeedbackPolicy",
    "lqr_gains",
    "make_controller",
    "make_plan",
    "riccati_coefficients",
    "status_columns",
]
