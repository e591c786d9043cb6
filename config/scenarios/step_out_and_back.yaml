# The escortee steps out of the camera's view (walks alongside the robot), then comes back.
description: Escortee steps out of view and back; the robot halts, prompts, re-acquires.
venue: mall
world: {kind: mall, seed: 7, route_length_m: 50}
escortee:
  identity: 910007
  script:
    - {kind: follow, duration_s: 10}
    - {kind: step_aside, duration_s: 6, side: left, beside: true}
    - {kind: rejoin, duration_s: 6}
    - {kind: follow, duration_s: 60}
crowd: {count: 5, lookalikes: 0, crossing_fraction: 0.2, seed: 7}
duration_s: 120
seed: 7
expect:
  outcome: arrived
  modes_visited: [halted]
  max_reacquire_latency_s: 3.0
  prompts_min: 1
