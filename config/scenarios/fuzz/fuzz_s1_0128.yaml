# Fuzzed escort 128 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0128
description: Fuzzed escort 128 of `sim --fuzz N --seed 1`.
venue: mall
world:
  seed: 6752
  route_length_m: 53.0
  light_gain: 0.61
escortee:
  identity: 978483
  behaviour:
    preferred_gap_m: 0.87
    preferred_speed_mps: 1.57
    reaction_time_s: 1.09
    episodes:
    - kind: step_out
      start_s: 12.02
      duration_s: 7.89
      side: right
    - kind: close
      start_s: 26.37
      duration_s: 9.06
      gap_m: 0.72
    - kind: hesitate
      start_s: 48.3
      duration_s: 3.46
crowd:
  count: 3
  crossing_fraction: 0.06
  standing_fraction: 0.12
  seed: 5596
perception:
  box_noise_px: 0.81
  miss_probability: 0.05
  latency_s: 0.04
  labels_from: geometry
duration_s: 199.0
seed: 1959400559
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
