time_step: 0.001
t_ab: 1.5
t_ba: 3.0
cycles: 3
model_error:
  exact_model: false
  seed: 0
  mass_spread: 0.05
  payload_mass: 0.5
  known_friction_fraction: 0.5
run:
  solver:
    max_iterations: 100
    relative_tolerance: 1.0e-10
    absolute_tolerance: 1.0e-14
    input_tolerance: 1.0e-09
    min_eigenvalue: 1.0e-09
    initial_regularization: 0.001
    min_regularization: 1.0e-09
    max_regularization: 1000000000000.0
    regularization_factor: 4.0
    rounding_tolerance: 1.0e-12
    extrapolation: false
    max_extrapolation: 50.0
    coarsening: 10
    coarse_iterations: 300
    screen_iterations: 20
    abandon_ratio: 10.0
    refined_starts: 2
    starts: [zero]
    random_starts: 0
    random_seed: 0
    start_workers: 0
    subproblem: proximal
    min_step: 0.001
  simulator:
    integration_scheme: runge_kutta3
    max_step_size: 0.001
    accuracy: 1.0e-06
    use_error_control: true
    start_time: 0.0
    target_realtime_rate: 0.0
    publish_every_time_step: false
  controllers:
    cii_iterations: 1
    cii_horizon_knots: 50
    cii_jacobian_reuse: 1
    cii_mode: deterministic
    cii_worker: thread
    rti_horizon_knots: 50
    rti_regularization: 1.0e-09
    gate_tolerance: 1.0e-06
    budget_periods: 1.0
  perturbations:
  - start: 0.48
    stop: 0.68
    amplitude: [10.0, 10.0, 10.0, 2.0, 2.0, 2.0]
  - start: 4.64
    stop: 4.84
    amplitude: [-10.0, -10.0, -10.0, -2.0, -2.0, -2.0]
  sweep:
    count: 2
    start: [0.2, 12.0]
    duration: [0.1, 0.3]
    amplitude: [-10.0, 10.0]
    scale: [1.0, 1.0, 1.0, 0.2, 0.2, 0.2]
