# A mass-spring-damper driven by a force (docs/modeling.md works through it):
# m = 2 kg, c = 1 N s/m, k = 8 N/m; position x1 [m], velocity x2 [m/s], force u [N].
# White force noise of intensity q = 0.5 N^2 s enters the velocity: Sigma_22 = q / m^2.
# Sigma_11 = 1e-6 m^2/s is a small position noise: the package needs Sigma positive
# definite; it does not change M = B^T Sigma^-1 B = 1 / q (Sigma is diagonal).
# Event: position x1(T) >= 0.2 m at T = 2 s, from rest.
qeelgs:
  ros__parameters:
    system:
      state_dim: 2
      A: [0.0, 1.0,
          -4.0, -0.5]
      B: [0.0,
          0.5]
      Sigma: [1.0e-6, 0.0,
              0.0, 0.125]
    event:
      w: [1.0, 0.0]
      threshold: 0.2
    initial_state:
      x0: [0.0, 0.0]
    horizon: 2.0
    sample_time: 0.01
