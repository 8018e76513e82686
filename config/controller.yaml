# iLQR-MPC settings (paper Section III-IV). Weights are the paper's Table 1, iLQR-MPC row.
# Q, R, Q_f are diagonal: give the diagonal.
horizon: 40                 # N
sample_time_s: 0.1          # T
iterations: 2               # iLQR iterations per MPC step (paper: 2)
weights:
  q_diag: [100, 100, 100, 1, 1, 1, 100, 100, 100, 1, 1, 1]
  r_diag: [1, 1, 1, 1]
  qf_diag: [100, 100, 100, 100, 100, 100, 100, 100, 100, 100, 100, 100]
tau:                        # Eq. (12) stage weights tau_i
  schedule: decaying        # decaying (tau_i = 1 for i <= n, n / i after) or paper_literal (alpha N / i)
  alpha: 10.0
  n: 10
augmented_lagrangian:       # Eq. (9)-(11)
  mu_initial: 1.0
  kappa: 5.0                # mu+ = kappa mu, 1 < kappa <= 10
  mu_max: 1.0e+6
  violation_tol: 1.0e-3     # a bound counts as violated above this (u units)
regularization:             # Eq. (21)
  gamma_initial: 0.0
  gamma_min: 1.0e-6
  gamma_max: 1.0e+8
  gamma_factor: 10.0
line_search:                # Eq. (23)-(24)
  eps_initial: 1.0
  eps_factor: 0.5
  eps_min: 1.0e-3
  z_min: 0.0                # accept when actual / expected reduction > z_min
warm_start: feedback        # feedback (shifted plan rolled out with its gains) or open_loop (paper)
initial_sequence: hover     # hover or paper_eq25 (u1,3 = 4 + sin t, u2,4 = 3 + cos t)
reference: flatness         # flatness (dynamically consistent) or zero_angle (paper Eq. 26 as printed)
rate_lag:                   # attitude_rate: body rates follow the setpoint late (PX4 rate loop, ESCs, motors);
  identify: true            # measured online; the setpoint asks for the plan's rates at now + period/2 + lag
  max_s: 0.1                # candidate lags 0, step_s, ..., max_s (docs/solver.md "Rate setpoint lead")
  step_s: 0.005
  average_time_s: 2.0       # squared prediction errors averaged over this time
tracking:                   # docs/solver.md "Tracking weights": Table 1's weights acquire the reference,
  enabled: true             #   stiffer ones track it once the vehicle is on it (gusts: 1.3 -> 0.9 cm)
  position_weight_scale: 10.0   # x the position and velocity entries of q_diag while tracking
  capture_error_m: 0.05     # tracking starts once the position error stayed below this ...
  capture_time_s: 1.0       #   ... for this long
  release_error_m: 0.3      # and ends when it grows past this (back to q_diag as given)
  min_rate_hz: 40.0         # only while the MPC is stepped this fast (ticks between re-plans); 10 Hz: never
                            # (and only with estimation enabled)
estimation:                 # docs/estimation.md: offset-free MPC (force, torque, thrust scale estimated)
  enabled: true             # false = the estimation-free controller, bit for bit
  actuation_delay:          # setpoint sent -> acting at the rotors, beyond the measured state age
    identify: true          # chosen online: the candidate 0, step, ... max_s that predicts telemetry best
    identify_with_attitude_rate: false  # attitude_rate: start_s, fixed (the vehicle's rate loop makes the
                            #   torques; rate_lag leads the setpoint; docs/estimation.md "Actuation delay")
    start_s: 0.0            # the delay until (or, identify: false, instead of) the identified one
    max_s: 0.08
    step_s: 0.01
    average_time_s: 2.0     # prediction errors averaged over this time
  compensate_latency: true  # the solver starts from the state predicted over age + actuation delay
  prediction_step_s: 0.02   # the filter's RK4 substeps (at most this and T): the vehicle is continuous
  use_odometry_covariance: true   # R from ODOMETRY's covariance diagonal when it carries one
  telemetry_std:            # 1-sigma telemetry noise otherwise (an EKF2-output level)
    position_m: 0.02
    velocity_m_s: 0.05
    attitude_rad: 0.01
    rate_rad_s: 0.05
  unmodelled:               # white accelerations the model lacks: q = sigma^2 * time_s
    accel_m_s2: 0.1         # 1 % g: thrust ripple the model misses within a sample (vibration is far above
    time_s: 0.02            #   the ODOMETRY bandwidth and absent from an EKF's velocity)
    angular_fraction: 0.05  # of the largest angular acceleration (actuator; attitude_rate: 1)
  force:                    # world frame: random walk of a gust's intensity q = 2 (gust * m g)^2 / gust_time_s
    gust_fraction_of_weight: 0.025
    gust_time_s: 2.0
    prior_fraction_of_weight: 0.2
    range_fraction_of_weight: 0.5
    vertical_fraction: 0.0    # z's prior and gust std relative to x, y: 0 = no vertical force, the thrust scale
                              #   carries the vertical channel (s T + f_z is all it observes; docs/estimation.md)
  torque:                   # body frame, per axis of the largest rotor moment M_max
    change_fraction_of_max: 0.02
    change_time_s: 5.0
    prior_fraction_of_max: 0.05
    range_fraction_of_max: 0.3
  thrust_scale:             # s multiplies the rotor wrench (mass error, weak rotors, battery, hover)
    change: 0.02
    change_time_s: 10.0
    prior_std: 0.3
    min: 0.4
    max: 2.0
  drag:                     # rotor drag force -c (vx, vy, 0) (world frame), c per kg of mass in 1/s
    change_per_kg_1_s: 0.05
    change_time_s: 10.0
    prior_per_kg_1_s: 0.3
    max_per_kg_1_s: 1.5
  innovation_gate_chi2: 50.8      # 12 degrees of freedom: a good sample is refused ~1e-6 of the time
  innovation_average_time_s: 1.0  # the gate scales with the recent average normalized innovation
  reset_after_rejections: 10
  decouple_rotation: true         # no covariance between (p, v, f, s, c) and (angles, rates, t)
  solver_rotation: telemetry      # the solver starts from the measured angles and rates (or filter)
