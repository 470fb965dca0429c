# A mass-spring-damper driven by a force (docs/modeling.md works through it):
# m = 2 kg, c = 1 N s/m, k = 8 N/m; position x1 [m], velocity x2 [m/s], force u [N].
# White force noise of intensity q = 0.5 N^2 s enters the velocity only: Sigma = G q G^T
# with G = [0, 1/m]^T is singular. The force enters where the noise does (range(B) lies in
# range(Sigma)), so M = B^T Sigma^+ B = 1 / q and the energy is the divergence, in nats.
# Event: position x1(T) >= 0.2 m at T = 2 s, from rest.
qeelgs:
  ros__parameters:
    system:
      state_dim: 2
      A: [0.0, 1.0,
          -4.0, -0.5]
      B: [0.0,
          0.5]
      Sigma: [0.0, 0.0,
              0.0, 0.125]
    event:
      w: [1.0, 0.0]
      threshold: 0.2
    initial_state:
      x0: [0.0, 0.0]
    horizon: 2.0
    sample_time: 0.01
