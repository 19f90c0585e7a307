# The default subject's tracking, placement, EMG and fatigue on the MuJoCo MyoArm body (MoBL, Holzbaur 2005).
# The body model and its sources: docs/myoarm.md. Anthropometrics are not used by this body (MoBL is not scaled).
name: myoarm
description: The paper's subject (default profile) with the MuJoCo MyoArm (MoBL) arm and muscles instead of the built-in model.
anthropometrics:
  sex: male
  age_y: 23
  height_cm: 180.4
  mass_kg: 93.2
  handedness: right
model: myoarm
strength_scale: 1.0
placement:
  reach_fraction: 0.75
  shoulder_above_hand_m: 0.15
  shoulder_lateral_m: 0.0
  elbow_swivel_deg: 20.0
motor:
  delay_s: 0.12
  prediction_fraction: 0.45
  stiffness_n_m: 300.0
  damping_ns_m: 20.0
  internal_mass_kg: 3.0
  noise_fraction: 0.05
  noise_floor_n: 0.3
  noise_bandwidth_hz: 3.0
muscle:
  activation_tau_s: 0.012
  deactivation_tau_s: 0.045
  update_rate_hz: 125.0
emg:
  gains_v:
    lateral_deltoid: 1.0e-3
    anterior_deltoid: 1.0e-3
    biceps_brachii: 1.0e-3
    pectoralis_major: 1.0e-3
  noise_floor_v: 3.0e-6
  amplitude_exponent: 1.0
  f_low_hz: 60.0
  f_high_hz: 120.0
  fatigue_mdf_drop: 0.35
fatigue:
  fatigue_rate_per_s: 0.00825
  recovery_rate_per_s: 0.00076
  develop_gain_per_s: 10.0
  relax_gain_per_s: 10.0
