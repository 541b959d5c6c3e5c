"""The default multi-start: starts that overflow are dropped without a floating-point
warning, screening abandons and merges starts by their costs, the refinement candidates
come from both grids, and a result a user should look at is reported."""

import dataclasses
import os
import subprocess
import sys
import textwrap
import threading
import warnings

import numpy as np
import pytest

from cofc_drake.plants.drake_examples import make_pendulum_swing_up_problem, make_quadrotor_problem
from cofc_drake.plants.multi_input import make_two_link_arm_problem
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver
from cofc_drake.solvers.starts import (
    SolveWarning,
    Start,
    auto_workers,
    choose_candidates,
    inputs_for,
    result_warnings,
    screen,
)


def test_four_input_plant_drops_the_starts_that_overflow_and_reaches_the_snopt_optimum():
    """Drake's QuadrotorPlant (12 states, 4 thrusts). The random thrust sequences tumble
    the quadrotor into its Euler angles' singularity: their roll-outs overflow, and a NaN
    cost must neither rank first (np.argmin returns a NaN's index) nor warn."""
    problem = make_quadrotor_problem()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ours = SuccessiveApproximationSolver(problem).solve()
    assert [w for w in caught if issubclass(w.category, RuntimeWarning)] == []
    assert np.isfinite(ours.cost) and np.all(np.isfinite(ours.u)) and np.all(np.isfinite(ours.x))
    starts = {r["name"]: r for r in ours.diagnostics["starts"]}
    overflowed = [name for name, r in starts.items() if "not finite" in r.get("dropped", "")]
    assert {"random 0", "random 1", "random 2"} <= set(overflowed)
    assert all(name not in ours.diagnostics["survivors"] for name in overflowed)
    hover = np.full(4, problem.system.m() * problem.system.g() / 4)
    reference = solve_by_transcription(problem, initial_inputs=inputs_for(problem, hover))
    assert reference.success
    assert ours.cost <= 1.005 * reference.cost, (ours.cost, reference.cost)
    assert ours.diagnostics["warnings"] == []


def test_a_guess_whose_roll_out_overflows_is_an_error_naming_the_knot():
    problem = make_quadrotor_problem()
    tumbling = np.tile([problem.u_max[0], 0.0, 0.0, 0.0], (problem.num_knots, 1))  # one rotor
    solver = SuccessiveApproximationSolver(problem)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ValueError,
                           match=r"rolls out from x0 to a non-finite state at knot 7 \(t = 0.175 s\)"):
            solver.solve(tumbling)
        with pytest.raises(ValueError, match=r"no start of the multi-start solve could be used \("
                                             r"'tumbling': its roll-out from x0 is not finite from knot"):
            solver.solve([Start("tumbling", tumbling)])


def record(name, cost, status="converged", **more):
    return {"name": name, "cost": cost, "status": status, **more}


def test_screening_abandons_far_starts_and_merges_starts_on_the_same_path():
    records = [record("a", 1.0), record("b", 20.0, "max_iterations"), record("c", 1.00001, "max_iterations"),
               record("d", 1.00001, "max_iterations"), record("e", 50.0)]
    plans = [np.zeros((4, 1)), np.ones((4, 1)), np.full((4, 1), 0.005), np.full((4, 1), 0.5), np.ones((4, 1))]
    screen(records, plans, abandon_ratio=10.0, iterations=20, scale=np.array([1.0]))
    assert plans[1] is None
    assert "abandoned after 20 iterations: cost 20, more than 10 times" in records[1]["dropped"]
    assert plans[2] is None and records[2]["dropped"].startswith("merged into 'a' after 20 iterations")
    assert plans[3] is not None  # the same cost, other inputs: another optimum, perhaps
    assert plans[4] is not None  # converged: nothing is saved by abandoning it
    assert "dropped" not in records[0] and "dropped" not in records[3]


def test_candidates_come_from_the_coarse_and_the_fine_grid_and_are_distinct():
    records = [record("a", 1.0, fine_cost=9.0), record("b", 1.0 + 1e-9, fine_cost=0.5),
               record("c", 2.0, fine_cost=1.0), record("d", 3.0, fine_cost=None)]
    plans = [np.zeros(1)] * 4
    # "b" is the cheapest on the fine grid but at the coarse cost of "a": the same optimum
    assert choose_candidates(records, plans, 2) == [0, 2]
    records[1]["cost"] = 1.5
    assert choose_candidates(records, plans, 2) == [0, 1]
    assert choose_candidates(records, plans, 1) == [0]
    plans[0] = None  # dropped
    assert choose_candidates(records, plans, 3) == [1, 2, 3]


def test_a_plan_far_above_the_coarse_grid_or_ending_far_from_its_target_is_reported():
    problem = make_pendulum_swing_up_problem()

    @dataclasses.dataclass
    class Plan:
        cost: float
        x: np.ndarray

    upright = np.tile([np.pi, 0.0], (3, 1))
    texts = result_warnings(problem, Plan(3.0, upright), [record("zero", 1.0)])
    assert len(texts) == 1 and texts[0].startswith(
        "the refined plan costs 3, 3 times the cheapest coarse-grid plan (start 'zero': 1)")
    hanging = np.zeros((3, 2))  # terminal cost 0.5 * 100 * pi^2 = 493.5
    texts = result_warnings(problem, Plan(500.0, hanging), [record("zero", 400.0)])
    assert len(texts) == 1
    assert texts[0].startswith("the terminal cost is 99% of the plan's cost (493.48 of 500)")
    assert result_warnings(problem, Plan(1.0, upright), [record("zero", 0.9)]) == []


def test_a_swing_up_that_cannot_reach_the_top_says_so():
    """With 0.3 N m and 1 s the pendulum cannot leave the bottom: the solve warns, in its
    diagnostics and as a SolveWarning, that the terminal cost dominates."""
    problem = make_pendulum_swing_up_problem(torque_limit=0.3, horizon=1.0)
    options = SolverOptions(random_starts=1, start_workers=1)
    with pytest.warns(SolveWarning, match="the terminal cost is 100% of the plan's cost"):
        solution = SuccessiveApproximationSolver(problem, options=options).solve()
    assert solution.diagnostics["warnings"][0].startswith("the terminal cost is 100%")
    with warnings.catch_warnings():
        warnings.simplefilter("error", SolveWarning)
        SuccessiveApproximationSolver(make_pendulum_swing_up_problem(), options=options).solve()


@pytest.mark.parametrize("subproblem", ["proximal", "sweep"])
def test_a_screened_start_resumes_where_it_stopped(subproblem):
    """Screening stops every start after a few iterations and resumes the survivors: with
    mu and the strategy's state handed over, 12 + 18 iterations are 30, to the bit."""
    problem = make_two_link_arm_problem(time_step=0.05)
    u0 = inputs_for(problem, 0.0)

    def solver(iterations):
        options = SolverOptions(max_iterations=iterations, subproblem=subproblem)
        return SuccessiveApproximationSolver(problem, options=options)

    whole, _ = solver(30).iterate(u0)
    first, state = solver(12).iterate(u0)
    rest, _ = solver(18).iterate(first.u, resume=state)
    assert whole.iterations == 30 and first.iterations + rest.iterations == 30
    np.testing.assert_array_equal(rest.u, whole.u)
    if subproblem == "proximal":  # without the state mu starts afresh, and the iterates part
        restarted, _ = solver(18).iterate(first.u)
        assert not np.array_equal(restarted.u, whole.u)


def test_starts_run_in_parallel_only_where_forking_is_safe():
    """One process per core and start by default; serially while another thread runs (a
    fork copies only the calling thread, and a lock held by another would stay held)."""
    cores = len(os.sched_getaffinity(0))
    assert auto_workers(1) == 1
    if threading.active_count() == 1:
        assert auto_workers(6) == min(cores, 6)
    stop = threading.Event()
    server = threading.Thread(target=stop.wait, name="a server")
    server.start()
    try:
        assert auto_workers(6) == 1
    finally:
        stop.set()
        server.join()


def test_a_start_whose_solve_raises_is_dropped_and_the_others_go_on(monkeypatch):
    problem = make_pendulum_swing_up_problem(horizon=2.0)
    iterate = SuccessiveApproximationSolver.iterate

    def failing(self, u, **kwargs):
        if np.all(u == problem.u_max):
            raise np.linalg.LinAlgError("Singular matrix")
        return iterate(self, u, **kwargs)

    monkeypatch.setattr(SuccessiveApproximationSolver, "iterate", failing)
    options = SolverOptions(random_starts=1, start_workers=1)
    with pytest.warns(SolveWarning):  # 2 s are too short to swing up
        solution = SuccessiveApproximationSolver(problem, options=options).solve()
    starts = {r["name"]: r for r in solution.diagnostics["starts"]}
    assert starts["upper bound"]["dropped"] == "its solve failed: LinAlgError: Singular matrix"
    assert "upper bound" not in solution.diagnostics["survivors"] and np.isfinite(solution.cost)


def test_forked_starts_after_a_box_qp_in_this_process_do_not_hang():
    """proxsuite's dense QP runs OpenMP regions; once this process has run one, a forked start
    inherited its OpenMP pool without the pool's threads and spun in its first QP for good.
    The workers now run OpenMP on one thread. In a subprocess, so that a hang fails the test."""
    script = textwrap.dedent("""
        from cofc_drake import SolverOptions, SuccessiveApproximationSolver
        from cofc_drake.plants.thermal import make_jacketed_reactor_problem
        problem = make_jacketed_reactor_problem()  # its starts run on its own grid, by box QPs
        here = SuccessiveApproximationSolver(problem, options=SolverOptions(start_workers=1)).solve()
        forked = SuccessiveApproximationSolver(problem, options=SolverOptions(start_workers=2)).solve()
        print(here.cost, forked.cost)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    here, forked = (float(value) for value in done.stdout.split())
    assert forked == here
