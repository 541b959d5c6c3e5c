"""Thermal and chemical plants of the kinds users bring: stiff, and not defined at the origin.

Both are `SymbolicVectorSystem`s (so the solver's loops are compiled from their expressions)
with an Arrhenius rate exp(-E / T), which divides by the temperature T: the state 0 is outside
where they are defined, and the compiled loops are first called where the problem starts.

- `make_jacketed_reactor_problem`: an exothermic reaction A -> B in a tank whose jacket
  exchanges heat at 60 /s. That mode is stiff for the solver's coarse grid: RK4 takes it at
  the problem's 20 ms (H lambda = -1.2) but lets it grow at the 5x coarser grid's 100 ms
  (`cofc_drake.solvers.coarsening`), where every start's roll-out overflows.
- `make_heated_body_problem`: one temperature, a surface reaction heating it and a heater.
"""

from __future__ import annotations

import numpy as np
from pydrake.symbolic import Variable, exp
from pydrake.systems.primitives import SymbolicVectorSystem

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem


def make_jacketed_reactor_problem(*, exchange: float = 60.0, horizon: float = 4.0,
                                  time_step: float = 0.02) -> OptimalControlProblem:
    """The reactor from c = 0.9, T = 330 K to c = 0.3 at 360 K, the jacket's temperature
    q in [280, 370] K as input.

    Dynamics: c' = 0.5 (1 - c) - r, T' = 0.5 (330 - T) + 150 r - exchange (T - q), with the
    rate r = 5e6 exp(-6000 / T) c. Cost: 1/2 [100 (c - 0.3)^2 + 0.01 (T - 360)^2] at T_end
    and h 1/2 [10 (c - 0.3)^2 + 1e-3 (T - 360)^2 + 1e-4 (q - 330)^2] per knot.
    """
    c, temperature, jacket = Variable("c"), Variable("T"), Variable("q")
    rate = 5e6 * exp(-6000.0 / temperature) * c
    system = SymbolicVectorSystem(state=[c, temperature], input=[jacket], dynamics=[
        0.5 * (1.0 - c) - rate,
        0.5 * (330.0 - temperature) + 150.0 * rate - exchange * (temperature - jacket)])
    target = [0.3, 360.0]
    return OptimalControlProblem(
        system, x0=[0.9, 330.0], horizon=horizon, time_step=time_step, u_min=[280.0], u_max=[370.0],
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 0.01]), target=target),
        running_cost=QuadraticRunningCost(state_weight=np.diag([10.0, 0.001]), state_reference=target,
                                          input_weight=[[1e-4]], input_reference=[330.0]))


def make_heated_body_problem(*, activation: float = 1500.0, **problem) -> OptimalControlProblem:
    """A body heated by an exothermic surface reaction (rate exp(-activation / T)), cooled
    towards 290 K, with a heater of +-40 K/s, from 295 K to 340 K in 2 s on 50 ms knots
    (`problem` overrides any argument of `OptimalControlProblem`).

    Dynamics: T' = -0.2 (T - 290) + 3000 exp(-activation / T) + q. Cost: 1/2 10 (T - 340)^2 at
    the end and h 1/2 1e-3 q^2 per knot.
    """
    temperature, heat = Variable("T"), Variable("q")
    system = SymbolicVectorSystem(state=[temperature], input=[heat], dynamics=[
        -0.2 * (temperature - 290.0) + 3.0e3 * exp(-activation / temperature) + heat])
    return OptimalControlProblem(system, **{
        "x0": [295.0], "horizon": 2.0, "time_step": 0.05, "u_min": [-40.0], "u_max": [40.0],
        "terminal_cost": QuadraticTerminalCost(weight=[[10.0]], target=[340.0]),
        "running_cost": QuadraticRunningCost(input_weight=[[1e-3]]), **problem})
