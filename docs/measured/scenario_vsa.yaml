plant:
  beta: 0.05
  kmin: 1.0
  eps: 0.5
  alpha: 5.0
x0: [0.6, 0.0, 0.0, 0.0]
horizon: 10.0
time_step: 0.01
u_min: 0.0
u_max: 1.0
run:
  solver:
    max_iterations: 300
    relative_tolerance: 1.0e-09
    absolute_tolerance: 1.0e-14
    input_tolerance: 1.0e-09
    min_eigenvalue: 3.0e-05
    initial_regularization: 1.0e-06
    min_regularization: 1.0e-09
    max_regularization: 1000000000000.0
    regularization_factor: 4.0
    rounding_tolerance: 1.0e-12
    extrapolation: true
    max_extrapolation: 50.0
    coarsening: 5
    coarse_iterations: 300
    screen_iterations: 20
    abandon_ratio: 10.0
    refined_starts: 2
    starts: [zero, midpoint, lower bound, upper bound, problem policy]
    random_starts: 3
    random_seed: 0
    start_workers: 0
    subproblem: proximal
    min_step: 0.001
  simulator:
    integration_scheme: runge_kutta5
    max_step_size: 0.01
    accuracy: 1.0e-09
    use_error_control: true
    start_time: 0.0
    target_realtime_rate: 0.0
    publish_every_time_step: false
  controllers:
    cii_iterations: 1
    cii_horizon_knots: 0
    cii_jacobian_reuse: 1
    cii_mode: deterministic
    cii_worker: thread
    rti_horizon_knots: 50
    rti_regularization: 1.0e-09
    gate_tolerance: 1.0e-06
    budget_periods: 1.0
  perturbations:
  - start: 1.0
    stop: 1.45
    amplitude: [-0.12]
  - start: 7.0
    stop: 7.45
    amplitude: [-0.2]
  sweep:
    count: 2
    start: [0.5, 8.0]
    duration: [0.2, 0.6]
    amplitude: [-0.2, 0.2]
    scale: []
