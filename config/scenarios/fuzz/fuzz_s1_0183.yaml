# Fuzzed escort 183 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0183
description: Fuzzed escort 183 of `sim --fuzz N --seed 1`.
venue: hospital
world:
  kind: hospital
  seed: 4289
  route_length_m: 31.4
  light_gain: 1.38
escortee:
  identity: 947496
  behaviour:
    preferred_gap_m: 2.33
    preferred_speed_mps: 0.87
    reaction_time_s: 0.46
crowd:
  count: 12
  lookalikes: 2
  crossing_fraction: 0.14
  standing_fraction: 0.24
  seed: 3948
perception:
  box_noise_px: 1.24
  miss_probability: 0.054
  latency_s: 0.082
  labels_from: geometry
duration_s: 147.2
seed: 1941848624
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
