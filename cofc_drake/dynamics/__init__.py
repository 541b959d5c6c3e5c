"""The discrete map of a Drake system and its derivatives.

- `discrete`: `DiscreteDynamics`, x_{k+1} = F(x_k, u_k) with exact Jacobians, its
  inner loops (`cofc_drake.kernels`) and `simulator_config_for`;
- `symbolic_field`, `pinocchio_bridge`: the faster sources of f and its Jacobian (a
  system's Expression form, a MultibodyPlant rebuilt in pinocchio);
- `linearization`: the model (5) along a trajectory, the value recursion (11)-(12),
  the cQP coefficients and the condensed subproblem's inputs.
"""
