# Fuzzed escort 98 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0098
description: Fuzzed escort 98 of `sim --fuzz N --seed 1`.
venue: hospital
world:
  kind: hospital
  seed: 9910
  route_length_m: 55.3
  light_gain: 1.02
escortee:
  identity: 939264
  behaviour:
    preferred_gap_m: 2.01
    preferred_speed_mps: 0.84
    reaction_time_s: 0.71
crowd:
  count: 8
  crossing_fraction: 0.54
  standing_fraction: 0.01
  seed: 3345
perception:
  box_noise_px: 1.95
  miss_probability: 0.034
  latency_s: 0.076
  labels_from: geometry
duration_s: 213.6
seed: 1404295130
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
