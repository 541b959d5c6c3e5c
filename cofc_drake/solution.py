"""The solver's result: the optimal plan and the per-knot cQP coefficients of (18)."""

from __future__ import annotations

import dataclasses
import io
import json
import pathlib

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from cofc_drake.dynamics.linearization import CQPCoefficients, Trajectory
from cofc_drake.files import read_arrays, write_bytes_atomically

FORMAT_VERSION = 1
MAX_FILE_BYTES = 2**30
"""The most a solution file may inflate to (1 GiB; a 1500-knot UR10 plan needs about 5 MB)."""

_ARRAYS = ("t", "u", "x", "hessian", "feedback_gain", "gradient", "R", "r", "cost_history")


@dataclasses.dataclass
class Solution(Trajectory):
    """An optimal plan u_opt, x_opt and the coefficients CI needs along it.

    The cQP at knot k (eq. (18), discrete form) is::

        du* = argmin_{u_min - u_k <= du <= u_max - u_k}  1/2 du' H_k du + du' (G_k dx + g_k)

    with H_k = hessian[k], G_k = feedback_gain[k] = l_ux + B' R_{k+1} A and
    g_k = gradient[k] = l_u + B' r_{k+1}.

    Attributes:
        t: Knot times t_0..t_N (N+1,).
        u: Inputs u_0..u_{N-1} (N, m), held over [t_k, t_{k+1}).
        x: States x_0..x_N (N+1, n).
        hessian: H_k (N, m, m), positive definite.
        feedback_gain: G_k (N, m, n).
        gradient: g_k (N, m).
        R: Lyapunov-type R_k (N+1, n, n), eq. (11).
        r: Co-state r_k (N+1, n), eq. (12).
        u_min, u_max: The input bounds (m,).
        cost: Cost of the plan.
        cost_history: Cost after each accepted iteration, starting with the initial guess.
        iterations: Iterations performed.
        status: "converged", "max_iterations" or "no_descent".
        regularization: Final value of the shift added to the cQP Hessian.
        seconds: Wall time of the solve.
        problem_fingerprint: `OptimalControlProblem.fingerprint()` of the problem solved.
        diagnostics: JSON-friendly facts about the solve; for a multi-start, per start
            its name, costs on the coarse and the problem's grid, iterations, status,
            seconds or why it was dropped (``"starts"``), the refinements and the one
            kept, and warnings (see `SuccessiveApproximationSolver.solve`).
        state_multipliers: On a problem whose state bounds the solve kept, their
            multipliers nu_k (N+1, n) at the plan (row 0 zero; > 0 where an upper bound
            holds, < 0 a lower one), already in r and g: r is the co-state (12') of the
            bounded problem's Lagrangian (`cofc_drake.solvers.multipliers`). None otherwise.
    """

    t: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    cost_history: np.ndarray
    iterations: int
    status: str
    regularization: float
    seconds: float = 0.0
    problem_fingerprint: str = ""
    diagnostics: dict = dataclasses.field(default_factory=dict)
    state_multipliers: np.ndarray | None = None

    @property
    def cqp(self) -> CQPCoefficients:
        """The cQP (18) along the plan, the coefficients CI uses."""
        return CQPCoefficients(self.hessian, self.feedback_gain, self.gradient)

    @property
    def time_step(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def num_knots(self) -> int:
        return len(self.u)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def u_trajectory(self) -> PiecewisePolynomial:
        """u_opt as a zero-order hold (the input the plant receives)."""
        breaks = self.t
        samples = np.vstack([self.u, self.u[-1:]]).T
        return PiecewisePolynomial.ZeroOrderHold(breaks, samples)

    def x_trajectory(self) -> PiecewisePolynomial:
        """x_opt, interpolated linearly between knots (exact at the knots)."""
        return PiecewisePolynomial.FirstOrderHold(self.t, self.x.T)

    def save(self, path) -> pathlib.Path:
        """Writes the solution to an ``.npz`` file with a format version."""
        path = pathlib.Path(path)
        meta = {
            "format_version": FORMAT_VERSION,
            "cost": self.cost, "iterations": self.iterations, "status": self.status,
            "regularization": self.regularization, "seconds": self.seconds,
            "problem_fingerprint": self.problem_fingerprint,
            "diagnostics": self.diagnostics,
        }
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        if self.state_multipliers is not None:
            arrays["state_multipliers"] = self.state_multipliers
        buffer = io.BytesIO()
        np.savez_compressed(buffer, meta=np.array(json.dumps(meta)), u_min=self.u_min,
                            u_max=self.u_max, **arrays)
        return write_bytes_atomically(path, buffer.getvalue())

    @classmethod
    def load(cls, path, *, expected_fingerprint: str | None = None) -> Solution:
        """Reads a file written by `save`.

        Raises:
            ValueError: if the file is corrupt, of another format version, or (with
                `expected_fingerprint`) was made for a different problem.
        """
        path = pathlib.Path(path)
        data = read_arrays(path, limit_bytes=MAX_FILE_BYTES, kind="solution file")
        unreadable = f"{path} is not a readable cofc-drake solution file"
        try:
            meta = json.loads(str(data["meta"]))
        except (KeyError, json.JSONDecodeError) as error:
            raise ValueError(f"{unreadable}: no JSON metadata ({error})") from error
        if not isinstance(meta, dict):
            raise ValueError(f"{unreadable}: its metadata is a {type(meta).__name__}, not a mapping")
        version = meta.get("format_version")
        if version != FORMAT_VERSION:
            raise ValueError(f"{path} has format_version={version!r}; this cofc-drake reads {FORMAT_VERSION}")
        if expected_fingerprint is not None and meta.get("problem_fingerprint") != expected_fingerprint:
            raise ValueError(f"{path} was solved for problem {meta.get('problem_fingerprint')!r}, "
                             f"not the current problem {expected_fingerprint!r}")
        try:
            arrays = {name: np.asarray(data[name], dtype=float) for name in (*_ARRAYS, "u_min", "u_max")}
            if "state_multipliers" in data:
                arrays["state_multipliers"] = np.asarray(data["state_multipliers"], dtype=float)
            solution = cls(**arrays, cost=float(meta["cost"]), iterations=int(meta["iterations"]),
                           status=str(meta["status"]), regularization=float(meta["regularization"]),
                           seconds=float(meta["seconds"]),
                           problem_fingerprint=str(meta["problem_fingerprint"]),
                           diagnostics=dict(meta.get("diagnostics") or {}))
        except KeyError as error:
            raise ValueError(f"{unreadable}: it has no {error}") from error
        except (TypeError, ValueError) as error:
            raise ValueError(f"{unreadable}: {error}") from error
        solution._check_shapes(path)
        return solution

    def _check_shapes(self, origin) -> None:
        num_knots, m = self.u.shape
        n = self.x.shape[1]
        expected = {"t": (num_knots + 1,), "x": (num_knots + 1, n), "hessian": (num_knots, m, m),
                    "feedback_gain": (num_knots, m, n), "gradient": (num_knots, m),
                    "R": (num_knots + 1, n, n), "r": (num_knots + 1, n), "u_min": (m,),
                    "u_max": (m,), "state_multipliers": (num_knots + 1, n)}
        for name, shape in expected.items():
            if getattr(self, name) is not None and getattr(self, name).shape != shape:
                raise ValueError(
                    f"{origin}: {name} has shape {getattr(self, name).shape}, expected {shape}")


def concatenate_solutions(solutions, *, start_time: float = 0.0) -> Solution:
    """Plays `solutions` one after another as one plan (a composite task such as (27)).

    Each solution's knots are shifted to start where the previous one ended;
    its last state is dropped in favour of the next solution's first, so that at
    a boundary knot every controller measures the state error against the plan
    of the sub-task that starts there. All must share the time step, the state
    and input sizes and the bounds. Costs and iteration counts are summed; the
    result's fingerprint lists the parts.

    Raises:
        ValueError: for an empty list or parts that do not fit together.
    """
    solutions = list(solutions)
    if not solutions:
        raise ValueError("concatenate_solutions needs at least one solution")
    first = solutions[0]
    for i, s in enumerate(solutions):
        if not isinstance(s, Solution):
            raise ValueError(f"solutions[{i}] is a {type(s).__name__}, not a Solution")
        if not np.isclose(s.time_step, first.time_step, rtol=1e-9, atol=0):
            raise ValueError(f"solutions[{i}] has time step {s.time_step!r}, "
                             f"solutions[0] has {first.time_step!r}")
        if s.x.shape[1] != first.x.shape[1] or s.u.shape[1] != first.u.shape[1]:
            raise ValueError(f"solutions[{i}] has {s.x.shape[1]} states and {s.u.shape[1]} inputs, "
                             f"solutions[0] {first.x.shape[1]} and {first.u.shape[1]}")
        if not (np.array_equal(s.u_min, first.u_min) and np.array_equal(s.u_max, first.u_max)):
            raise ValueError(f"solutions[{i}] has other input bounds than solutions[0]")

    def stack(name, keep_last):
        parts = [getattr(s, name) for s in solutions]
        if keep_last:
            parts = [p[:-1] for p in parts[:-1]] + [parts[-1]]
        return np.concatenate(parts)

    num_knots = sum(s.num_knots for s in solutions)
    multipliers = None  # joined as the states are: a part without any holds none
    if any(s.state_multipliers is not None for s in solutions):
        parts = [np.zeros_like(s.x) if s.state_multipliers is None else s.state_multipliers
                 for s in solutions]
        multipliers = np.concatenate([part[:-1] for part in parts[:-1]] + [parts[-1]])
    return Solution(
        t=start_time + first.time_step * np.arange(num_knots + 1),
        u=stack("u", False), x=stack("x", True), hessian=stack("hessian", False),
        feedback_gain=stack("feedback_gain", False), gradient=stack("gradient", False),
        R=stack("R", True), r=stack("r", True), u_min=first.u_min.copy(), u_max=first.u_max.copy(),
        cost=float(sum(s.cost for s in solutions)), cost_history=np.array([]),
        iterations=int(sum(s.iterations for s in solutions)),
        status="converged" if all(s.converged for s in solutions) else "mixed",
        regularization=max(s.regularization for s in solutions),
        seconds=float(sum(s.seconds for s in solutions)),
        problem_fingerprint="+".join(s.problem_fingerprint for s in solutions),
        state_multipliers=multipliers,
    )
