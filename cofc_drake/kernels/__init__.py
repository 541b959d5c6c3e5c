"""The solver's inner loops, each written once, and the machine code they compile to.

- `loops` and `integrators`: the sequential loops (roll-outs, forward passes, the value
  recursion, derivatives along a trajectory, CII's whole iteration) as numba kernels on
  a plant's ``field``;
- `compiler`: writes one module per plant (its ``field`` from `source.FieldSource`, the
  integrator and the loops), compiles it, caches it, and wraps it as `CompiledLoops`;
- `python`: `PythonLoops`, the same loops in numpy for plants without a compiled field
  (a Drake system with AutoDiffXd only, or no numba);
- `qp`: the small box QP in machine code; `multibody`: a robot arm's M(q)^-1 u and its
  derivatives; `cache`: where the machine code lives and the checks on that place.

`cofc_drake.dynamics.discrete.DiscreteDynamics.loops` is one of the two; the solver calls it
without asking which.
"""
