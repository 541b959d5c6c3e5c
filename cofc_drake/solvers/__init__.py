"""The offline solver and its parts.

- `solver`: `SuccessiveApproximationSolver` and `SolverOptions`, the front: the
  iterations, the stopping tests, the `Solution`;
- `strategies`, `proximal`, `subproblem`: the subproblem of an iteration (the exact
  linear-quadratic subproblem (5) by default, or the paper's sweep (11)-(14));
- `starts`: the default multi-start (coarse grids, screening, refinements, warnings);
- `reference`: SNOPT or IPOPT on the same discrete problem, the independent check.
"""
