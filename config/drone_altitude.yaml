# The paper's drone altitude gate (ERRATA 1): altitude x1 [m], climb rate x2 [m/s],
# commanded acceleration u [m/s^2], Sigma = 0.5^2 I, T = 1 s, event {x1(T) >= a}.
# R_T^2 = 0.25 exactly; for p0 = 0.7 -> p1 = 0.9, E_min = 1.1465554336...
qeelgs:
  ros__parameters:
    system:
      state_dim: 2
      A: [0.0, 1.0,
          0.0, 0.0]
      B: [0.0,
          1.0]
      Sigma: [0.25, 0.0,
              0.0, 0.25]
    event:
      w: [1.0, 0.0]
      threshold: 0.0
    initial_state:
      x0: [0.0, 0.0]
    horizon: 1.0
    sample_time: 0.1
