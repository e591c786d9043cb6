# Fuzzed escort 67 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0067
description: Fuzzed escort 67 of `sim --fuzz N --seed 1`.
venue: hospital
world:
  kind: hospital
  seed: 2022
  route_length_m: 41.8
  light_gain: 1.15
escortee:
  identity: 986355
  behaviour:
    preferred_gap_m: 2.12
    preferred_speed_mps: 1.0
    reaction_time_s: 0.57
crowd:
  count: 12
  crossing_fraction: 0.35
  standing_fraction: 0.06
  seed: 6029
perception:
  box_noise_px: 1.64
  miss_probability: 0.035
  latency_s: 0.049
  labels_from: geometry
duration_s: 176.1
seed: 261071334
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
