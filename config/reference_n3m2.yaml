# A system like the paper's reference validation script: n = 3 states, m = 2 inputs,
# stable drift (eigenvalues -0.5, -1, -2), Sigma = 0.2 I, T = 1 s, event {x1(T) >= a}.
# The script's own system is not stated (ERRATA 6); docs/validation.md compares the
# figures of this one with the paper's table.
qeelgs:
  ros__parameters:
    system:
      state_dim: 3
      A: [-0.5, 1.0, 0.0,
          0.0, -1.0, 0.5,
          0.0, 0.0, -2.0]
      B: [0.0, 0.0,
          1.0, 0.0,
          0.0, 1.0]
      Sigma: [0.2, 0.0, 0.0,
              0.0, 0.2, 0.0,
              0.0, 0.0, 0.2]
    event:
      w: [1.0, 0.0, 0.0]
      threshold: 0.0
    initial_state:
      x0: [0.0, 0.0, 0.0]
    horizon: 1.0
    sample_time: 0.01
