"""Sub-problem (26) in crocoddyl, for the peer comparison of bench_ur10.py (benchmark-only).

The same discrete problem as `cofc_drake.diagrams.ur10_experiment.subtask_problem`:
pinocchio model of the same URDF with the same reflected rotor inertia (pinocchio's
armature), dynamics qddot = M(q)^-1 u (ABA at zero velocity with gravity off, so
that neither C nor G enters), crocoddyl's semi-implicit Euler on the same knots,
cost 1/2 e' (2 Wx) e + sum h 1/2 u' (2 Wu) u, and the same box. `check` confirms
that our map costs crocoddyl's inputs as crocoddyl does.

With state bounds (issue #24's peers), in two forms: crocoddyl's own, a quadratic
barrier cost on the state residual (`ActivationModelQuadraticBarrier`, soft: its weight
sets how far the bounds give), solved by `SolverBoxFDDP`; and mim-solvers' `SolverCSQP`
with the bounds as hard inequality constraints on x_k (and the input box as constraints
on u_k, CSQP's way of keeping it), from the model's ``g`` rows.
"""

from __future__ import annotations

import time

import crocoddyl
import numpy as np
import pinocchio

try:  # after crocoddyl, whose libraries it needs loaded (the wheel's rpath misses cmeel's boost)
    import mim_solvers
except ImportError:  # the barrier form alone
    mim_solvers = None

from cofc_drake.diagrams.ur10_experiment import U_MAX, W_U, W_X, X_A, X_B
from cofc_drake.plants.ur10 import ur10_urdf_path

ARMATURE = 0.1  # as models/ur10/make_ur10_urdf.py


def pinocchio_model():
    model = pinocchio.buildModelFromUrdf(ur10_urdf_path())
    model.gravity.linear[:] = 0.0
    model.armature[:] = ARMATURE
    return model


class ComputedTorqueModel(crocoddyl.DifferentialActionModelAbstract):
    """(25): qddot = M(q)^-1 u, its derivatives from pinocchio's ABA derivatives at v = 0.

    With `constraints` (x_min, x_max, u_min, u_max): inequality rows g = [x; u] on a
    running node, g = x on the terminal one (`terminal`), for mim-solvers' CSQP."""

    def __init__(self, state, costs, model, *, constraints=None, terminal: bool = False):
        rows = 0 if constraints is None else (12 if terminal else 18)
        super().__init__(state, 6, costs.nr, 0 if terminal else rows, 0, rows if terminal else 0, 0)
        self.costs = costs
        self.model = model
        self.zero = np.zeros(6)
        self.constrained = constraints is not None
        if self.constrained:
            x_min, x_max, u_min, u_max = constraints
            self.g_lb = x_min if terminal else np.concatenate([x_min, u_min])
            self.g_ub = x_max if terminal else np.concatenate([x_max, u_max])

    def calc(self, data, x, u=None):
        if u is None:
            self.costs.calc(data.costs, x)
            if self.constrained:
                data.g[:] = x
        else:
            data.xout[:] = pinocchio.aba(self.model, data.pinocchio, x[:6], self.zero, u)
            self.costs.calc(data.costs, x, u)
            if self.constrained:
                data.g[:12], data.g[12:] = x, u
        data.cost = data.costs.cost

    def calcDiff(self, data, x, u=None):
        if u is None:
            self.costs.calcDiff(data.costs, x)
            if self.constrained:
                data.Gx[:, :] = np.eye(12)
            return
        if self.constrained:
            data.Gx[:12, :], data.Gx[12:, :] = np.eye(12), 0.0
            data.Gu[:12, :], data.Gu[12:, :] = 0.0, np.eye(6)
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


def shooting_problem(name: str, time_step: float, horizon: float, *, state_bounds=None,
                     barrier_weight: float = 0.0, constrained: bool = False):
    """The sub-problem as a crocoddyl shooting problem; with `state_bounds` (x_min, x_max)
    either a quadratic barrier of `barrier_weight` on every node's state or, `constrained`,
    the bounds (and the input box) as the nodes' inequality constraints."""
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
    constraints = None
    if state_bounds is not None and constrained:
        constraints = (*state_bounds, -U_MAX, U_MAX)
    elif state_bounds is not None:
        for costs, weight in ((running, barrier_weight / time_step), (terminal, barrier_weight)):
            # the running cost is integrated (times h): per node the same weight as the end's
            costs.addCost("limits", crocoddyl.CostModelResidual(
                state, crocoddyl.ActivationModelQuadraticBarrier(crocoddyl.ActivationBounds(*state_bounds)),
                crocoddyl.ResidualModelState(state, np.zeros(12), 6)), weight)
    run = crocoddyl.IntegratedActionModelEuler(
        ComputedTorqueModel(state, running, model, constraints=constraints), time_step)
    run.u_lb, run.u_ub = -U_MAX, U_MAX
    end = crocoddyl.IntegratedActionModelEuler(
        ComputedTorqueModel(state, terminal, model, constraints=constraints, terminal=True), 0.0)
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
                   feasible_start: bool = False, max_iterations: int = 20000, threads: int = 1,
                   state_bounds=None, barrier_weight: float = 0.0) -> dict:
    """crocoddyl's SolverBoxFDDP with its default settings on `threads` threads (the
    shooting problem's calc/calcDiff over the knots), with the barrier on `state_bounds`
    when given; returns cost (the barrier's included), time and trace."""
    problem, num_knots = shooting_problem(name, time_step, horizon, state_bounds=state_bounds,
                                          barrier_weight=barrier_weight)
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


def solve_csqp(name: str, time_step: float, horizon: float, *, state_bounds, max_iterations: int = 500,
               tolerance: float = 1e-6, qp_tolerance: float = 1e-8, max_qp_iterations: int = 10000) -> dict:
    """mim-solvers' SolverCSQP on the sub-problem with `state_bounds` (x_min, x_max) and the
    input box as hard constraints, from u = 0 and x = x0 at every node (CSQP's usual
    infeasible start); `tolerance` is its termination tolerance on the KKT residual and
    `qp_tolerance` its inner QP's absolute tolerance (relative 0)."""
    problem, num_knots = shooting_problem(name, time_step, horizon, state_bounds=state_bounds,
                                          constrained=True)
    solver = mim_solvers.SolverCSQP(problem)
    solver.termination_tolerance = tolerance
    solver.eps_abs, solver.eps_rel = qp_tolerance, 0.0
    solver.max_qp_iters = max_qp_iterations
    start = time.perf_counter()
    converged = solver.solve([problem.x0.copy()] * (num_knots + 1), [np.zeros(6)] * num_knots, max_iterations,
                             False)
    seconds = time.perf_counter() - start
    return {"cost": float(solver.cost), "iterations": int(solver.iter), "seconds": seconds,
            "converged": bool(converged), "qp_iterations": int(solver.qp_iters), "u": np.array(solver.us),
            "x": np.array(solver.xs)}
