# "Our Table 1" (docs/probe.md): the paper's protocol (paper-2021.yaml) with a landscape probe before
# each set, under the `resist` exercise preset. Run: myoseek protocol run paper-2021-probed-resist --seed 1 --json
# The protocol of De las Casas et al. (2021): warm-up, isometric calibration, then three sets of
# two back-to-back trials with the paper's muscle weight vectors (lateral deltoid, anterior deltoid,
# biceps brachii, pectoralis major). The paper ran each set on a different day: the rests between
# sets are marked full_recovery so the simulated subject starts each set rested.
name: paper-2021-probed-resist
description: >
  One healthy subject, ellipse orientation optimised by ESC with EMG biofeedback; sets
  W_m = [1,5,3,5], [3,5,1,1], [1,1,5,5], two trials each, convergence when theta stays within
  +/-10 deg for 10 s.
defaults:
  t_rev_s: 2.0
  max_duration_s: 120
  stop_on_convergence: true
  theta0_deg: 0
  esc: {a: 0.1, omega: 1.0, omega_l: 0.1, omega_h: 0.5, k: 1000, phase: 0.0}
  seeker: classic  # the paper's ESC, numbers unchanged
  exercise: resist
steps:
  - warmup: {duration_s: 60, theta_deg: 0, message: "Warm-up: follow the blue dot"}
  - calibration: {rest_s: 5, repetitions: 3, contraction_s: 4, rest_between_s: 30}
  - set: {name: "Set 1", weights: [1, 5, 3, 5], trials: 2, rest_between_trials_s: 0, probe: true}
  - rest: {duration_s: 300, message: "Rest", full_recovery: true}
  - set: {name: "Set 2", weights: [3, 5, 1, 1], trials: 2, rest_between_trials_s: 0, probe: true}
  - rest: {duration_s: 300, message: "Rest", full_recovery: true}
  - set: {name: "Set 3", weights: [1, 1, 5, 5], trials: 2, rest_between_trials_s: 0, probe: true}
