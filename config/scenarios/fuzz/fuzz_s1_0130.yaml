# Fuzzed escort 130 of `sim --fuzz N --seed 1`.
# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)
name: fuzz_s1_0130
description: Fuzzed escort 130 of `sim --fuzz N --seed 1`.
venue: hospital
world:
  kind: hospital
  seed: 2946
  route_length_m: 40.7
  light_gain: 1.29
escortee:
  identity: 968028
  behaviour:
    preferred_gap_m: 1.68
    preferred_speed_mps: 1.51
    reaction_time_s: 0.78
crowd:
  count: 8
  lookalikes: 1
  crossing_fraction: 0.33
  standing_fraction: 0.05
  seed: 6446
perception:
  box_noise_px: 2.34
  miss_probability: 0.012
  latency_s: 0.091
  labels_from: geometry
duration_s: 173.1
seed: 1566098119
expect:
  invariants:
  - no_giving_up
  - min_gap
  - resumes_when_moving
  - no_waiting_on_waiting
  - motion_limits
  - arrives
