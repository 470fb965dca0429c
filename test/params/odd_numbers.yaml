# Numbers as YAML 1.2 (and rcl) read them; lists mixing integers and doubles.
/**:
  ros__parameters:
    system:
      state_dim: 2
      A: [0, 1., 0, -0]
      B: [0, 1e0]
      Sigma: [.25, 0, 0, 2.5e-1]
    event: {w: [1, -0], threshold: -0}
    initial_state: {x0: [.5, -0.]}
    horizon: 1
    sample_time: 1e-3
    max_plan_steps: 5000
