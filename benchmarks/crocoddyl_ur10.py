"""Sub-problem (26) in crocoddyl, for the peer comparison of bench_ur10.py (benchmark-only).

The same discrete problem as `cofc_drake.diagrams.ur10_experiment.subtask_problem`:
pinocchio model of the same URDF with the same reflected rotor inertia (pinocchio's
armature), dynamics qddot = M(q)^-1 u (ABA at zero velocity with gravity off, so
that neither C nor G enters), crocoddyl's semi-implicit Euler on the same knots,
cost 1/2 e' (2 Wx) e + sum h 1/2 u' (2 Wu) u, and the same box. `check` confirms
that our map costs crocoddyl's inputs as crocoddyl does.
"""

from __future__ import annotations

import time

import crocoddyl
import numpy as np
import pinocchio

from cofc_drake.diagrams.ur10_experiment import U_MAX, W_U, W_X, X_A, X_B
from cofc_drake.plants.ur10 import ur10_urdf_path

ARMATURE = 0.1  # as models/ur10/make_ur10_urdf.py


def pinocchio_model():
    model = pinocchio.buildModelFromUrdf(ur10_urdf_path())
    model.gravity.linear[:] = 0.0
    model.armature[:] = ARMATURE
    return model


class ComputedTorqueModel(crocoddyl.DifferentialActionModelAbstract):
    """(25): qddot = M(q)^-1 u, its derivatives from pinocchio's ABA derivatives at v = 0."""

    def __init__(self, state, costs, model):
        super().__init__(state, 6, costs.nr)
        self.costs = costs
        self.model = model
        self.zero = np.zeros(6)

    def calc(self, data, x, u=None):
        if u is None:
            self.costs.calc(data.costs, x)
        else:
            data.xout[:] = pinocchio.aba(self.model, data.pinocchio, x[:6], self.zero, u)
            self.costs.calc(data.costs, x, u)
        data.cost = data.costs.cost

    def calcDiff(self, data, x, u=None):
        if u is None:
            self.costs.calcDiff(data.costs, x)
            return
        pinocchio.computeABADerivatives(self.model, data.pinocchio, x[:6], self.zero, u)
        data.Fx[:, :6] = data.pinocchio.ddq_dq
        data.Fx[:, 6:] = 0.0  # no velocity dependence in (25)
        minv = data.pinocchio.Minv
        data.Fu[:, :] = np.triu(minv) + np.triu(minv, 1).T  # pinocchio fills the upper triangle
        self.costs.calcDiff(data.costs, x, u)

    def createData(self):
        return ComputedTorqueData(self)


class ComputedTorqueData(crocoddyl.DifferentialActionDataAbstract):
    def __init__(self, model):
        super().__init__(model)
        self.pinocchio = pinocchio.Data(model.model)
        self.costs = model.costs.createData(crocoddyl.DataCollectorAbstract())
        self.costs.shareMemory(self)


def shooting_problem(name: str, time_step: float, horizon: float):
    model = pinocchio_model()
    state = crocoddyl.StateVector(12)
    start, target = (X_A, X_B) if name == "AB" else (X_B, X_A)
    running = crocoddyl.CostModelSum(state, 6)
    running.addCost("u", crocoddyl.CostModelResidual(
        state, crocoddyl.ActivationModelWeightedQuad(2.0 * np.diag(W_U)),
        crocoddyl.ResidualModelControl(state, 6)), 1.0)
    terminal = crocoddyl.CostModelSum(state, 6)
    terminal.addCost("x", crocoddyl.CostModelResidual(
        state, crocoddyl.ActivationModelWeightedQuad(2.0 * np.diag(W_X[name])),
        crocoddyl.ResidualModelState(state, target, 6)), 1.0)
    run = crocoddyl.IntegratedActionModelEuler(ComputedTorqueModel(state, running, model), time_step)
    run.u_lb, run.u_ub = -U_MAX, U_MAX
    end = crocoddyl.IntegratedActionModelEuler(ComputedTorqueModel(state, terminal, model), 0.0)
    num_knots = int(round(horizon / time_step))
    return crocoddyl.ShootingProblem(start, [run] * num_knots, end), num_knots


class _Trace(crocoddyl.CallbackAbstract):
    def __init__(self, start):
        super().__init__()
        self.start = start
        self.points = []

    def __call__(self, solver, *args):
        self.points.append((int(solver.iter), float(solver.cost), time.perf_counter() - self.start))


def solve_box_fddp(name: str, time_step: float, horizon: float, *, initial_inputs=None,
                   feasible_start: bool = False, max_iterations: int = 20000, threads: int = 1) -> dict:
    """crocoddyl's SolverBoxFDDP with its default settings on `threads` threads (the
    shooting problem's calc/calcDiff over the knots); returns cost, time and trace."""
    problem, num_knots = shooting_problem(name, time_step, horizon)
    if threads != 1:  # the PyPI wheel is built without multithreading (and says so when set)
        problem.nthreads = threads
    us = [np.zeros(6)] * num_knots if initial_inputs is None else [np.array(u) for u in initial_inputs]
    xs = list(problem.rollout(us)) if (feasible_start or initial_inputs is not None) \
        else [problem.x0.copy()] * (num_knots + 1)
    solver = crocoddyl.SolverBoxFDDP(problem)
    start = time.perf_counter()
    trace = _Trace(start)
    solver.setCallbacks([trace])
    converged = solver.solve(xs, us, max_iterations, False)
    seconds = time.perf_counter() - start
    return {"cost": float(solver.cost), "iterations": int(solver.iter), "seconds": seconds,
            "converged": bool(converged), "u": np.array(solver.us), "trace": trace.points}
