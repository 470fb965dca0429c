# A vehicle approaching a stop line, position x [m] (the line at 0) and speed v [m/s]:
# it coasts for 1 s (light drag), then brakes for 1.5 s (the brakes add damping, and
# the pedal input has less authority on a wet road); speed noise grows while braking.
# The event is stopping short of the line, {-x(T) >= 0}, at T = 2.5 s, the sum of the
# segment durations. The schedule replaces system.A, system.B and system.Sigma.
qeelgs:
  ros__parameters:
    system:
      state_dim: 2
      segments: [coast, brake]
      coast:
        duration: 1.0
        A: [0.0, 1.0,
            0.0, -0.1]
        B: [0.0, 1.0]
        Sigma: [0.0025, 0.0,
                0.0, 0.09]
      brake:
        duration: 1.5
        A: [0.0, 1.0,
            0.0, -1.5]
        B: [0.0, 0.6]
        Sigma: [0.0025, 0.0,
                0.0, 0.25]
    event:
      w: [-1.0, 0.0]
      threshold: 0.0
    initial_state:
      x0: [-6.0, 4.0]
    sample_time: 0.1
