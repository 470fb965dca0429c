# A planar mobile base: positions (x, y) [m] and velocities [m/s], two acceleration
# inputs with light damping; the event is the base crossing the diagonal line
# (x + y) / sqrt(2) >= 1 m at T = 2 s. Velocity noise dominates; the initial
# position is known to +-5 cm (P0). Integers are accepted where doubles are expected.
qeelgs:
  ros__parameters:
    system:
      state_dim: 4
      A: [0, 0, 1, 0,
          0, 0, 0, 1,
          0, 0, -0.5, 0,
          0, 0, 0, -0.5]
      B: [0, 0,
          0, 0,
          1, 0,
          0, 1]
      Sigma: [0.01, 0, 0, 0,
              0, 0.01, 0, 0,
              0, 0, 0.09, 0,
              0, 0, 0, 0.09]
    event:
      w: [0.7071067811865476, 0.7071067811865476, 0, 0]
      threshold: 1.0
    initial_state:
      x0: [0, 0, 0.2, 0.2]
      P0: [0.0025, 0, 0, 0,
           0, 0.0025, 0, 0,
           0, 0, 0, 0,
           0, 0, 0, 0]
    horizon: 2.0
    sample_time: 0.05
