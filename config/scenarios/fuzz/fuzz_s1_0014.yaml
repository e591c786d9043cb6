# Fuzzed escort 14 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0014
description: Fuzzed escort 14 of `sim --fuzz N --seed 1`.
venue: hospital
world:
  kind: hospital
  seed: 9497
  route_length_m: 31.2
  light_gain: 0.8
escortee:
  identity: 951990
  behaviour:
    preferred_gap_m: 1.83
    preferred_speed_mps: 0.92
    reaction_time_s: 1.25
crowd:
  count: 13
  crossing_fraction: 0.55
  standing_fraction: 0.15
  seed: 4077
perception:
  box_noise_px: 1.32
  miss_probability: 0.049
  latency_s: 0.095
  labels_from: geometry
duration_s: 146.7
seed: 2066464077
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
