# Three-input example with an explicit effort weight R (the paper's "alternative
# penalties"): a damped 3-state joint model driven by a motor torque, a brake and a
# redundant torque channel; R prices the brake higher. Event: joint angle x1(T) >= 0.3 rad.
qeelgs:
  ros__parameters:
    system:
      state_dim: 3
      A: [0.0, 1.0, 0.0,
          -4.0, -0.8, 1.0,
          0.0, 0.0, -10.0]
      B: [0.0, 0.0, 0.0,
          0.0, -0.5, 0.0,
          10.0, 0.0, 10.0]
      Sigma: [0.01, 0.0, 0.0,
              0.0, 0.04, 0.0,
              0.0, 0.0, 0.25]
      R: [1.0, 0.0, 0.0,
          0.0, 4.0, 0.0,
          0.0, 0.0, 2.0]
    event:
      w: [1.0, 0.0, 0.0]
      threshold: 0.3
    initial_state:
      x0: [0.0, 0.0, 0.0]
    horizon: 1.5
    sample_time: 0.01
