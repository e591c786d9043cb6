# Defaults for every venue. Venue files in venues/ hold only overrides; robot files in
# robots/ describe one base. Units are in every key. Unknown keys are errors.
control:
  rate_hz: 50                  # fixed control-loop rate, independent of the camera
  max_perception_age_s: 0.3    # older perception counts as "subject not seen"
  driver_ack_timeout_s: 0.2    # base silent this long: stop and fault
  odometry_resync_mps: 0.15    # resync the speed profile from odometry beyond this

escort:
  cruise_speed_mps: 1.0        # comfortable for most adults (walking 1.3-1.4 m/s)
  min_creep_speed_mps: 0.25    # slowest non-zero speed: the escortee lags, or may be stopping
  follow_gap_m: 2.0            # paper: following when the gap is under 2 m
  lag_gap_m: 3.5               # creep speed reached at this gap
  halt_gap_m: 4.0              # this far behind (for stop_detection.hold_s): halt and prompt
  min_gap_m: 0.5               # the escortee never nearer than this (the fuzz's min_gap invariant)
  slowdown:
    law: linear                # linear | quadratic | sqrt (see escort_robot/config.py)
    exit_margin_m: 0.3         # hysteresis for leaving "slowing"
    exit_hold_s: 1.0           # ... held this long (at cruise speed meanwhile: the law gives
                               # cruise under the follow gap)
  stop_detection:
    probability: 0.6           # smoothed P(stopping) that counts as stopped
    hold_s: 0.5                # ... held this long before halting
    resume_probability: 0.6    # smoothed P(following)+P(lagging) that counts as moving
    resume_hold_s: 0.5
    start_grace_s: 2.0         # no stop detection this long after setting off or re-acquiring
  prompt:
    text: "Please follow me."
    lost_text: "I can't see you. Please step behind me."
    interval_s: 6.0
    max_prompts: 3
    lost_delay_s: 1.5          # halted because unseen: first prompt this late (a brief miss says nothing)
  lead_off:                    # halted: lead off first, as a guide does (README transition table)
    delay_s: 1.5               # after each prompt, this long for the escortee to move first
    speed_mps: 0.35            # lead off this fast: a follower visibly walks (under ~0.2 m/s reads as standing)
    watch_s: 3.0               # lead off this long, watching them follow (walking, or keeping up)
    max_gap_rate_mps: 0.3      # seen within lag_gap_m, gap growing slower: not walking away
    blind_gap_m: 3.0           # unseen, last measured this close: hidden below, beside or behind something
  lost_timeout_s: 20.0         # subject unseen this long: terminate
  unseen_grace_s: 0.5          # subject unseen this long while moving: halt and prompt
  acquire_timeout_s: 15.0      # no subject found after start: terminate
  arrival_radius_m: 0.5
  terminate:
    announce_text: "I am stopping the escort. Staff have been notified."
    call_staff: true

tracking:
  person_height_m: 1.7         # assumed height for range-from-box
  range_offset_m: 0.19         # box range (near side) -> body centre; measured: docs/tracking.md
  # The detector's box calibration; null: the model folder's box_calibration.json (measured,
  # docs/tracking.md), else the ideal detector's (0, 0, 0.47 m: the oracle's).
  box_top_inset_fraction: null  # its box top this fraction of the person's image height below the head
  box_bottom_inset_fraction: null  # ... its bottom this fraction above the feet
  box_width_m: null            # its box width of a walking adult cut at head and feet
  accel_noise_mps2: 1.5
  range_noise_fraction: 0.06
  lateral_noise_m: 0.08
  gate_probability: 0.999      # chi-square gate on the innovation
  max_position_sigma_m: 2.5
  reacquire_frames: 5          # consecutive consistent boxes that restart a track gone unseen
  bottom_cut_band_fraction: 0.1  # a top-cut box's bottom this close (fraction of image height) to the border counts as cut; 0.15: docs/tracking.md
  action_filter: hmm           # hmm | ema (tracking/README in the docs says why hmm)
  action_stay_probability: 0.97
  action_ema_alpha: 0.2
  action_hysteresis: 0.3       # measured: docs/tracking.md
  action_evidence_exponent: 0.25

perception:
  reid_threshold: null         # L2 embedding distance; null: the model's calibrated one (paper: 1.5)
  window_frames: 60            # action window w: 2 s at 30 fps
  gallery_size: 32             # recent confident views kept beside the reference (one per
                               # 10 frames: ~11 s; 8 forgot a close look within 3 s of standing far)
  use_motion_gate: true
  min_person_score: null       # detector score from which a box is a person; null: the model's own
  backend: auto                # auto | torch | onnx | onnx-int8 (the model folder's ONNX files);
                               # auto: torch bf16 on a CPU with AMX, else onnx-int8 (2.5x
                               # faster than torch bf16 on an AVX512-BF16 EPYC without AMX)
  precision: auto              # torch backend: auto | fp32 | bf16 autocast (auto: bf16 if native)
  real_detector: auto          # the fetched real-image detector beside the dense head:
                               # auto (when fetched) | on (required) | off
  real_detector_every_frames: 2  # it starts on every 2nd frame; the frames between fuse its last
                               # boxes (both on every frame miss 30 fps on 2 cores)
  real_detector_pipelined: true  # its boxes join the next frame (one frame late) so it never
                               # holds a frame up; false: each frame waits for its own
  threads: 1                   # torch / ORT / OpenCV threads; 1 is fastest end to end on 2
                               # cores beside the capture and control threads; null: all
  max_people: 20               # people per frame given person vectors (best scores first)
  # Which person is the escortee (the associator's gated rule, tracking/associator.py):
  # offsets in body heights (the predicted box's height), distances in L2 units of the
  # ReID embedding.
  motion_weight: 0.5           # matching cost of one body height of offset from the prediction
  motion_gate: 1.5             # body heights off the predicted box: not the escortee
  height_gate: 1.8             # ratio: a box 1.8x shorter or taller than predicted is not them
  confident_fraction: 0.6      # gallery update only for a match under 0.6 x the threshold,
  confident_margin: 0.3        # ... everyone else at least 0.3 farther,
  confident_motion: 0.5        # ... within 0.5 body heights of the prediction,
  gallery_anchor_factor: 1.5   # ... and within 1.5 thresholds of the reference
  gallery_every_frames: 10     # at most one gallery addition per 10 frames
  track_reid_factor: 3.0       # while tracking: a match under 3x the escortee's recent median
                               # ReID distance (floor: track_floor x the threshold); 0: off
  track_floor: 0.5             # fraction of the ReID threshold
  track_history_frames: 30     # the recent matches the median is taken over
  track_min_history: 10        # matches before the track threshold applies
  track_memory_frames: 30      # frames unmatched after which it is forgotten
  # Bystanders (tracking/associator.py; docs/evaluation.md): the other people of a confident
  # match's frame are remembered; someone nearer one of them than to the escortee's gallery
  # is not the escortee. Off by default: measured for and against, not yet for the network
  # fuzz. A venue whose crowd wears the escortee's colours may turn it on (90).
  bystander_memory_frames: 0   # frames remembered; 0: off
  bystander_size: 32           # bystander embeddings kept (the newest)
  bystander_margin: 0.0        # ... nearer a bystander by at least this much (L2)
  bystander_max_overlap: 0.2   # a box sharing more of its area with the subject's is no bystander
  action_min_valid_frames: null  # frames of the window the escortee must be seen in; null: half

venue:
  name: generic
  limits:
    normal:
      linear:  {velocity: 1.2, acceleration: 0.5, jerk: 1.0}    # m/s, m/s^2, m/s^3
      angular: {velocity: 1.0, acceleration: 1.5, jerk: 4.0}    # rad/s, rad/s^2, rad/s^3
    emergency:
      linear:  {velocity: 1.2, acceleration: 1.2, jerk: 5.0}
      angular: {velocity: 1.0, acceleration: 3.0, jerk: 10.0}

operator:
  host: 127.0.0.1              # bind to localhost unless configured otherwise
  port: 8765
  token: null                  # required for every endpoint that moves the robot

recording:
  frame_jpeg_width_px: 320
  frame_every_n: 3
  flush_interval_s: 1.0
