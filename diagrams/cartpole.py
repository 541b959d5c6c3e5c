"""Drake's cart-pole (``examples/multibody/cart_pole``) swung up under a force bound, as a `Case`.

The whole of a new plant: a scenario and a case, registered by one entry-point line
in ``pyproject.toml``; ``cofc-drake cartpole``, the sweep and Table I then run it.
"""

import dataclasses

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

from cofc_drake.dynamics.discrete import simulator_config_for
from cofc_drake.experiment import Case, RunOptions, Shorthand
from cofc_drake.perturbations import Pulse, PulseDistribution
from cofc_drake.plants.drake_examples import CART_POLE_URL, make_cart_pole_swing_up_problem

UPRIGHT = np.array([0.0, np.pi, 0.0, 0.0])
"""(cart x [m], pole angle [rad] from hanging, their rates) at the task's end."""


@dataclasses.dataclass
class CartPoleScenario:
    """From hanging at rest to upright at rest at T, |cart force| <= force_limit [N]."""

    force_limit: float = 40.0
    horizon: float = 3.0
    time_step: float = 0.02
    force_weight: float = 0.02
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
        perturbations=[Pulse(1.0, 1.2, [8.0])], simulator=simulator_config_for(0.02, 1e-8),
        sweep=PulseDistribution(count=1, start=[0.3, 2.5], duration=[0.1, 0.3], amplitude=[-8.0, 8.0])))


class CartPoleCase(Case):
    """Drake's cart-pole swung up to upright, a force pulse pushing the cart."""

    name = "cartpole"
    scenario_type = CartPoleScenario
    task_error_name = "|x(T) - upright|"
    success_threshold = 0.2
    shorthands = (Shorthand("horizon", "horizon", float, "T [s] (default 3)"),)

    def problems(self, scenario: CartPoleScenario):
        return {"swing_up": make_cart_pole_swing_up_problem(
            force_limit=scenario.force_limit, horizon=scenario.horizon, time_step=scenario.time_step,
            force_weight=scenario.force_weight)}

    def add_plant(self, builder, scenario: CartPoleScenario):
        plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)  # with its scene graph, for Meshcat
        plant.set_name(self.plant_name)
        Parser(plant).AddModelsFromUrl(CART_POLE_URL)
        plant.Finalize()
        return plant

    def task_error(self, experiment, log) -> float:
        return float(np.linalg.norm(log.final_state - UPRIGHT))
