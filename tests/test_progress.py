"""Progress: one plain line per stage off a terminal, a live bar on one, and a closing line
with the final figure either way."""

import io

import pytest

from cofc_drake import SolverOptions, SuccessiveApproximationSolver, make_pendulum_swing_up_problem
from cofc_drake.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_off_a_terminal_a_stage_is_one_line_with_its_final_figure():
    stream = io.StringIO()
    with Progress(300, title="solve on 300 knots", stream=stream, unit="iteration") as bar:
        for _ in range(3):
            bar.update(1)
            bar.set_postfix(cost="0.25")
        bar.close("converged after 3 iterations, cost 0.25")
    assert stream.getvalue() == "solve on 300 knots: converged after 3 iterations, cost 0.25\n"


def test_without_a_summary_the_closing_line_gives_the_count_and_the_last_figures():
    stream = io.StringIO()
    bar = Progress(10, title="sweep", stream=stream, unit="run", initial=4)
    bar.update(2)
    bar.set_postfix(best="1.5")
    bar.close()
    bar.close()  # a second close writes nothing more
    line = stream.getvalue()
    assert line.startswith("sweep: 6/10 run in ") and line.endswith(" s (best 1.5)\n")
    assert line.count("\n") == 1


def test_on_a_terminal_the_bar_redraws_and_is_replaced_by_the_closing_line():
    stream = Terminal()
    with Progress(300, title="solve on 300 knots", stream=stream) as bar:
        bar.update(3)
        bar.close("converged after 3 iterations")
    text = stream.getvalue()
    assert "\r" in text and "/300" in text  # the live bar (redrawn at most every 0.1 s)
    assert text.endswith("solve on 300 knots: converged after 3 iterations\n")


def test_disabled_prints_nothing():
    stream = Terminal()
    with Progress(5, title="quiet", stream=stream, enabled=False) as bar:
        bar.update(5)
    assert stream.getvalue() == ""


@pytest.mark.filterwarnings("ignore::cofc_drake.solvers.starts.SolveWarning")
def test_a_solve_that_converges_early_says_so_with_its_cost(capsys):
    problem = make_pendulum_swing_up_problem(horizon=3.5)
    solver = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=300))
    solution = solver.solve(initial_guess=0.0, progress=True)
    assert solution.converged and solution.iterations < 300
    err = capsys.readouterr().err
    assert "\x1b[" not in err and "\r" not in err
    assert err.startswith(f"solve on {problem.num_knots} knots: converged after {solution.iterations} "
                          f"iterations, cost {solution.cost:.6g} (")
