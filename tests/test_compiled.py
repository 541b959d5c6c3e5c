"""The numba-compiled loops against the Python loops they replace (``compiled=False``)."""

import pathlib
import re
import stat
import warnings

import numpy as np
import pytest
from pydrake.examples import AcrobotPlant

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.dynamics.discrete import DiscreteDynamics
from cofc_drake.dynamics.linearization import value_recursion
from cofc_drake.kernels import cache, compiler, loops, plant
from cofc_drake.plants.thermal import make_heated_body_problem
from cofc_drake.plants.variable_stiffness_joint import VariableStiffnessJoint
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver


def pair(system, integrator="rk4", **kwargs):
    return (DiscreteDynamics(system, time_step=0.01, integrator=integrator, **kwargs),
            DiscreteDynamics(system, time_step=0.01, integrator=integrator, compiled=False, **kwargs))


@pytest.mark.parametrize("integrator", ["rk4", "semi_implicit_euler"])
def test_compiled_step_and_rollout_equal_the_python_loops(integrator):
    fast, slow = pair(AcrobotPlant(), integrator, input_port="elbow_torque")
    assert fast.kernels is not None and slow.kernels is None
    rng = np.random.default_rng(0)
    x0, u = rng.uniform(-1, 1, 4), rng.uniform(-2, 2, (300, 1))
    np.testing.assert_allclose(fast.rollout(x0, u, 0.3), slow.rollout(x0, u, 0.3), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.step(x0, u[0], 0.2), slow.step(x0, u[0], 0.2), rtol=1e-14, atol=1e-14)
    # a strided, read-only view is accepted (copied to the compiled layout), not recompiled for
    view = np.broadcast_to(x0, (2, 4))[0]
    np.testing.assert_allclose(fast.step(view, u[0]), slow.step(view, u[0]), rtol=1e-14, atol=1e-14)
    # the map's Jacobians A, B in machine code too (the symbolic [f_x, f_u] chained through
    # the integrator's stages), equal to numpy's chain of the same Jacobian
    assert fast.loops.has_jacobians
    points, inputs, times = rng.uniform(-1, 1, (7, 4)), rng.uniform(-2, 2, (7, 1)), 0.01 * np.arange(7)
    for got, expected in zip(fast.steps_and_jacobians(points, inputs, times),
                             slow.steps_and_jacobians(points, inputs, times), strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


# a 1 s horizon leaves most of the joint's energy: the solve says so
@pytest.mark.filterwarnings("ignore::cofc_drake.solvers.starts.SolveWarning")
def test_compiled_backward_recursion_and_forward_passes_equal_the_python_loops():
    system = VariableStiffnessJoint()
    fast, _ = pair(system, input_port="actuator_position")
    rng = np.random.default_rng(1)
    num, n = 60, 4
    a = np.eye(n) + 0.05 * rng.normal(size=(num, n, n))
    lxx = np.einsum("kij,klj->kil", a, a) * 0.01
    lx = rng.normal(size=(num, n))
    R_end, r_end = np.diag([3.0, 1.0, 0.0, 0.0]), rng.normal(size=n)
    got = fast.kernels.value_recursion(a, lxx, lx, R_end, r_end)
    want = value_recursion(a, lxx, lx, r_end, R_end)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    # the two forward passes, through a whole solve: the same iterates to rounding
    costs = []
    for dynamics_compiled in (True, False):
        problem = OptimalControlProblem(
            system, x0=[0.6, 0, 0, 0], horizon=1.0, time_step=0.01, u_min=[0.0], u_max=[1.0],
            input_port="actuator_position",
            terminal_cost=QuadraticTerminalCost(weight=np.diag([1.0, 0.1, 0.0, 0.0]), target=[0.0] * 4),
            running_cost=QuadraticRunningCost(num_states=4, num_inputs=1, input_weight=[1e-3]),
            compiled=dynamics_compiled)
        assert (problem.dynamics.kernels is not None) == dynamics_compiled
        for subproblem in ("proximal", "sweep"):
            solution = SuccessiveApproximationSolver(problem, options=SolverOptions(
                subproblem=subproblem, max_iterations=15, starts=["midpoint"], random_starts=0,
                coarsening=1)).solve()
            costs.append((subproblem, solution.cost, solution.u))
    for (name, cost, u), (_, cost_py, u_py) in zip(costs[:2], costs[2:], strict=True):
        assert cost == pytest.approx(cost_py, rel=1e-10), name
        np.testing.assert_allclose(u, u_py, atol=1e-8)


def test_what_numba_cannot_compile_leaves_the_python_loops_with_a_warning(tmp_path, monkeypatch):
    with pytest.warns(RuntimeWarning, match="the compiled loops are not available"):
        assert compiler.load_kernels(["X[0] +* 2"], "rk4", 1) is None
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    monkeypatch.setenv(cache.CACHE_ENV, str(blocked))
    with pytest.warns(RuntimeWarning, match="the compiled loops are not available"):
        assert compiler.load_kernels(["-X[0] + 0.5 * U[0]"], "rk4", 1) is None


def test_a_plant_singular_at_the_origin_is_compiled_where_it_starts():
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the compiled loops, no warning
        problem = make_heated_body_problem()
        assert problem.dynamics.compile()
    python = make_heated_body_problem(compiled=False)
    u = np.random.default_rng(3).uniform(-40.0, 40.0, (problem.num_knots, 1))
    np.testing.assert_allclose(problem.dynamics.rollout(problem.x0, u), python.dynamics.rollout(python.x0, u),
                               rtol=1e-12)
    ours = SuccessiveApproximationSolver(problem).solve()
    reference = solve_by_transcription(problem)
    assert ours.cost <= reference.cost * (1 + 1e-6) + 1e-9, (ours.cost, reference.cost)


def test_a_plant_that_cannot_be_compiled_where_it_starts_says_at_which_state():
    with pytest.warns(RuntimeWarning, match=r"ZeroDivisionError.*at x = \[0\.0\], u = \[0\.0\]"):
        # another activation: its own source, compiled afresh, at T = 0
        problem = make_heated_body_problem(activation=1400.0, x0=[0.0])
        assert not problem.dynamics.compile()


@pytest.mark.parametrize("mode", [0o777, 0o775])
def test_a_cache_directory_others_can_write_is_refused(tmp_path, monkeypatch, mode):
    """numba reads its index with pickle: a cache others can write would run their code."""
    root = tmp_path / "shared"
    (root / "compiled").mkdir(parents=True)
    (root / "compiled").chmod(mode)
    monkeypatch.setenv(cache.CACHE_ENV, str(root))
    field = [f"-X[0] + {mode} * U[0]"]  # a field of its own: not loaded before in this process
    with pytest.warns(RuntimeWarning, match=rf"refusing the compiled-kernel cache .*compiled: it is writable "
                                            rf"by others \(mode {mode:o}\)"):
        assert compiler.load_kernels(field, "rk4", 1) is None
    assert not list((root / "compiled").iterdir())  # nothing written, nothing imported
    (root / "compiled").chmod(0o700)
    assert compiler.load_kernels([f"-X[0] + {mode + 1} * U[0]"], "rk4", 1) is not None


def test_a_cache_directory_made_here_is_private(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "fresh"))
    assert compiler.load_kernels(["-X[0] + 0.25 * U[0]"], "rk4", 1) is not None
    assert stat.S_IMODE((tmp_path / "fresh" / "compiled").stat().st_mode) & 0o077 == 0


def test_an_interrupted_compile_leaves_no_temporary_file(tmp_path):
    """numba cleans its temporary after an Exception only; a Ctrl-C must not leave one."""
    (tmp_path / "kept.nbi.tmp.0123456789abcdef").write_text("someone else's")
    with pytest.raises(KeyboardInterrupt):
        with cache.interrupted_writes_removed(tmp_path):
            (tmp_path / "f-1.py311.1.nbc.tmp.fedcba9876543210").write_bytes(bytes(2048))
            raise KeyboardInterrupt
    assert [p.name for p in tmp_path.iterdir()] == ["kept.nbi.tmp.0123456789abcdef"]


def test_each_loop_is_written_once_and_compiled_from_its_file():
    """A compiled module is the plant's field, then the integrators' and the loops' own
    files (their stub import left out): no loop is kept as a string anywhere."""
    source = compiler.module_source(["-X[0] + U[0]"], "rk4", 1)
    loops_text = pathlib.Path(loops.__file__).read_text()
    body = "".join(line for line in loops_text.splitlines(keepends=True)
                   if not line.startswith(compiler.STUB_IMPORT))
    assert source.endswith(body) and compiler.STUB_IMPORT not in source
    assert "step = rk4_step" in source
    names = re.findall(r"^def (\w+)\(", loops_text, re.M)
    assert {"rollout", "sweep_forward", "value_recursion", "gains_rollout", "sweep_iteration"} <= set(names)
    for name in names:  # defined once in a compiled module
        assert len(re.findall(rf"^def {name}\(", source, re.M)) == 1, name
    with pytest.raises(NotImplementedError, match="stub"):
        plant.step(np.zeros(1), np.zeros(1), 0.0, 0.01, np.zeros(1))
    assert plant.states(7) == 7 and plant.inputs(3) == 3  # the stubs pass a size through


def test_a_compiled_module_is_compiled_for_its_plants_sizes_and_refuses_others():
    """The sizes are constants of the module (its loops compile for them); an array of
    another size gets an error naming what does not fit, not a read past its end."""
    loops = compiler.load_kernels(["X[1]", "-X[0] + U[0] - 0.5 * U[1]"], "semi_implicit_euler", 2)
    module = loops._module
    assert module.states(2) == 2 and module.inputs(2) == 2
    x = module.rollout(np.array([0.1, 0.0]), np.ones((3, 2)), 0.0, 0.01)
    assert x.shape == (4, 2) and np.isfinite(x).all()
    with pytest.raises(ValueError, match="number of states"):
        module.rollout(np.zeros(3), np.ones((3, 2)), 0.0, 0.01)
    with pytest.raises(ValueError, match="number of inputs"):
        module.sweep_forward(np.zeros((2, 2)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3, 2)),
                             np.eye(3)[None], np.zeros((1, 3, 2)), np.zeros((1, 3)), -np.ones((1, 3)),
                             np.ones((1, 3)), -np.ones(3), np.ones(3), 0.0, 0.01)
