"""Controllers as Drake systems: ports ``estimated_state`` -> ``actuation``, ``status``."""

from cofc_drake.controllers.analytic import AnalyticStiffnessLaw
from cofc_drake.controllers.base import STATUS_FIELDS, SampledController, Status, status_columns
from cofc_drake.controllers.offline import (
    ConstrainedFeedbackController,
    FeedforwardController,
    GatedLinearFeedbackController,
    SaturatedLinearFeedbackController,
)
from cofc_drake.controllers.registry import (
    CONTROLLERS,
    ControllerOptions,
    Plan,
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
    ScheduledRealTimeIterationController,
)
from cofc_drake.controllers.updated import (
    ScheduledUpdatedController,
    UpdatedConstrainedFeedbackController,
)

__all__ = [
    "CONTROLLERS",
    "ControllerOptions",
    "Plan",
    "make_controller",
    "make_plan",
    "STATUS_FIELDS",
    "Status",
    "status_columns",
    "AnalyticStiffnessLaw",
    "ConstrainedFeedbackController",
    "FeedforwardController",
    "GatedLinearFeedbackController",
    "RealTimeIterationController",
    "RiccatiCoefficients",
    "RiccatiConstrainedFeedbackController",
    "SampledController",
    "SaturatedLinearFeedbackController",
    "ScheduledRealTimeIterationController",
    "ScheduledUpdatedController",
    "UpdatedConstrainedFeedbackController",
    "lqr_gains",
    "riccati_coefficients",
]
