# Fuzzed escort 31 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0031
description: Fuzzed escort 31 of `sim --fuzz N --seed 1`.
venue: hospital
world:
  kind: hospital
  seed: 6842
  route_length_m: 45.2
  light_gain: 1.08
escortee:
  identity: 953261
  behaviour:
    preferred_gap_m: 2.42
    preferred_speed_mps: 1.6
    reaction_time_s: 0.84
    episodes:
    - kind: hesitate
      start_s: 4.99
      duration_s: 1.59
    - kind: stop
      start_s: 14.96
      duration_s: 30.72
crowd:
  count: 0
  crossing_fraction: 0.54
  standing_fraction: 0.13
  seed: 4687
perception:
  box_noise_px: 2.01
  miss_probability: 0.032
  latency_s: 0.04
  labels_from: geometry
duration_s: 250.2
seed: 12007217
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
