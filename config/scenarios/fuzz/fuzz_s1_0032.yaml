# Fuzzed escort 32 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0032
description: Fuzzed escort 32 of `sim --fuzz N --seed 1`.
venue: airport
world:
  kind: airport
  seed: 2321
  route_length_m: 39.8
  light_gain: 0.61
escortee:
  identity: 968941
  behaviour:
    preferred_gap_m: 0.82
    preferred_speed_mps: 1.19
    reaction_time_s: 0.6
    episodes:
    - kind: hesitate
      start_s: 10.28
      duration_s: 1.86
    - kind: hesitate
      start_s: 24.9
      duration_s: 2.32
crowd:
  count: 11
  crossing_fraction: 0.49
  standing_fraction: 0.28
  seed: 2124
perception:
  box_noise_px: 1.76
  miss_probability: 0.023
  latency_s: 0.048
  labels_from: geometry
duration_s: 128.7
seed: 704709189
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
