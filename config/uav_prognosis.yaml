# uav_prognosis core configuration: the defaults, documented.
# Used by `uav-prognosis simulate/replay/stack --config FILE`; any subset of keys may be given,
# unknown keys are refused. Each key: meaning [unit]; allowed range.
# Generated from uav_prognosis/core/params.py: python -m uav_prognosis.param_files --write

# --- Li-Po pack of ``cells`` identical cells in series (eqs. 1-4).
battery:
  # cells in series (paper: 4S); range [1, 24]
  cells: 4
  # C_0, capacity of the new pack [Ah]; range (0, 1000]
  capacity_ah: 11.0
  # state of health, C_T = C_0 * SoH (eq. 4); range (0, 1]
  soh: 1.0
  # pack ohmic resistance R_int (4 x 8 mOhm) [ohm]; range [0, 10]
  r_int_ohm: 0.032
  # pack RC-pair resistance R_d (4 x 5 mOhm) [ohm]; range (0, 10]
  r_d_ohm: 0.02
  # pack RC-pair capacitance C_d (tau = R_d C_d = 30 s) [F]; range (0, 10000000.0]
  c_d_f: 1500.0
  # per-cell OCV polynomial lambda_0..lambda_n (eq. 3) [V]; range [-inf, inf]
  ocv_lambdas: [2.9664119335059955, -25.36695229871353, 77.26265715652019, -137.03074363261146, 167.97784086046474, -112.43980350790062, 30.802699375251986]
  # per-cell coefficient of SoC*ln(SoC) (eq. 3 has 1.0) [V]; range [-1000.0, 1000.0]
  ocv_lambda_ln: -11.12154293993541
  # how far a real pack's OCV may be from this curve, per cell (chemistry presets: lipo/liion fitted 0.01, lihv not fitted 0.04); ekf_health adapts the capacity only once the charge counted carries an OCV change well above it [V]; range [0, 1]
  ocv_error_v: 0.01
  # prior relative standard deviation of the usable capacity C_T = capacity_ah * soh below it (above it: capacity_rel_std_above): how far the real pack may be from it. 0.12 for a capacity that is only the label: packs flown until 80 % of it hold 80-100 % (RMS about the label 0.116); the Mini 2's gauge counts -12 %. `fit` writes 0.03 with the capacity it measures; a capacity_ah or soh given again later without it (replay --capacity-ah, -p, ros2 param set) is a label again: 0.12. The estimators that do not learn the capacity (ekf, coulomb) carry it as a considered parameter: their SoC's sensitivity to it and the model predictor's FE bounds, never their gain or SoC; ekf_health uses its own capacity posterior instead (prior: estimator.health_initial_capacity_std); range [0.0, 0.5]
  capacity_rel_std: 0.12
  # the same prior's relative standard deviation on the side above C_T (capacity_rel_std is then the side below: a split normal with its mode at C_T): packs fade, few hold more than their label (a new cell's tolerance, a few per cent at a UAV's 1-3 C), so the FE bounds' upper side narrows and the lower one stays. At most capacity_rel_std (a measured capacity, 0.03, stays symmetric). In the graph it acts in the prognosis node (its model predictor's upper side; the std below comes with battery_model_state) and, with estimator.capacity_evidence, in battery_estimator; range [0.0, 0.5]
  capacity_rel_std_above: 0.04
  # full-charge voltage per cell (Li-Po 4.20 V) [V]; range [2.0, 5.0]
  v_full_per_cell: 4.2
  # end of discharge per cell (paper: 12 V for 4S) [V]; range [1.5, 4.5]
  v_eod_per_cell: 3.0
  # Arrhenius temperature coefficient E_a/R of R_int and R_d: R(T) = R * exp(k (1/T - 1/T_ref)); 0 = no temperature dependence (fitted on the DJI flights: 2307 K, leave-one-flight-out 2151-2807 K; bench/fit_resistance_temperature.py) [K]; range [0, 20000]
  r_temp_coeff_k: 2350.0
  # temperature at which r_int_ohm and r_d_ohm hold [degC]; range [-40, 80]
  r_ref_temp_c: 25.0

# --- Hexarotor airframe, rotors, BLDC motors (eq. 5) and ESCs (eq. 6).
vehicle:
  # take-off mass incl. battery and payload [kg]; range (0, 100]
  mass_kg: 3.0
  # extra payload added to mass_kg [kg]; range [0, 100]
  payload_kg: 0.0
  # number of rotors (hexarotor: 6); range [1, 16]
  rotors: 6
  # rotor thrust T = k_thrust w^2 [N s^2/rad^2]; range (0, 1]
  k_thrust: 1.2e-05
  # rotor drag torque d w^2 (the paper's d) [N m s^2/rad^2]; range (0, 1]
  k_drag_torque: 1.8e-07
  # motor velocity constant [rpm/V]; range (0, 100000.0]
  motor_kv_rpm_per_v: 700.0
  # equivalent winding resistance R (eq. 5) [ohm]; range [0, 10]
  motor_r_ohm: 0.12
  # rotor + propeller inertia J_TP [kg m^2]; range (0, 1]
  motor_j_kgm2: 6e-05
  # viscous damping D_f [N m s/rad]; range [0, 1]
  motor_damping_nms: 2e-06
  # friction torque T_fric [N m]; range [0, 10]
  motor_friction_nm: 0.004
  # ESC power efficiency; range (0, 1]
  esc_efficiency: 0.95
  # C_d * frontal area of the airframe [m^2]; range [0, 100]
  drag_area_m2: 0.05
  # air density [kg/m^3]; range [0.5, 1.5]
  air_density_kgm3: 1.225
  # constant avionics/payload electrical power [W]; range [0, 5000]
  avionics_w: 10.0

# --- The paper's mission (Fig. 12): take-off to 20 m, then a circle of 785,400 m^2.
mission:
  # cruise altitude [m]; range (0, 1000]
  altitude_m: 20.0
  # take-off climb rate [m/s]; range (0, 20]
  climb_rate_mps: 2.0
  # circle radius (pi r^2 = 785,400 m^2) [m]; range [1, 10000]
  radius_m: 500.0
  # cyclic cruise speeds, one per segment [m/s]; range [0, 60]
  speed_profile_mps: [8.0, 11.0, 6.0, 10.0, 12.0, 7.0]
  # duration of each speed segment [s]; range [1, 3600]
  segment_s: 60.0
  # tangential acceleration between speeds [m/s^2]; range (0, 10]
  accel_mps2: 0.8
  # sensor rate (paper: Ts = 10 ms) [Hz]; range (0, 1000]
  sample_rate_hz: 100.0
  # end the flight when the truth reaches the SVT or EoD; range one of 'svt', 'eod'
  stop: svt
  # flight continues this long past the stop condition [s]; range [0, 3600]
  extra_time_s: 20.0
  # hard limit on the flight duration [s]; range [10, 86400]
  max_time_s: 7200.0

# --- Measurement noise of the simulated sensors (seeded).
noise:
  # add noise to the measured voltage and current; range [-inf, inf]
  enabled: true
  # pack voltage noise (white, Gaussian) [V]; range [0, 10]
  voltage_std_v: 0.05
  # current noise (white, Gaussian) [A]; range [0, 100]
  current_std_a: 0.3
  # constant current-sensor bias [A]; range [-100, 100]
  current_bias_a: 0.0

# --- SoC estimator (Coulomb counting, eq. 1; EKF, eq. 14 / Algorithm 1).
estimator:
  # estimator used downstream (ekf_health: EKF that also estimates R_int and capacity); range one of 'ekf', 'coulomb', 'ekf_health'
  kind: ekf
  # covariance profile; custom uses the q_/r_ values below; range one of 'default', 'paper', 'custom'
  profile: default
  # SoC the estimator believes at the first sample; range [0, 1]
  initial_soc: 1.0
  # EKF initial SoC standard deviation; range (0, 1]
  initial_soc_std: 0.3
  # EKF initial V_d standard deviation [V]; range (0, 10]
  initial_vd_std_v: 0.05
  # EKF: a start that may not be at rest (a pack loaded moments ago): the light-load samples from the first (light_load_c, for at least unrested_rest_s) are fitted with the RC pair's own relaxation; a polarisation decaying there (3 standard deviations) sets the SoC from the relaxed voltage at the first load; a rested pack, or a shorter idle, changes nothing; range [-inf, inf]
  unrested_start: true
  # EKF: how long the input must stay at light load from its first sample for the unrested start (unrested_start) to be read from it (at least 5 distinct readings) [s]; range (0, 3600]
  unrested_rest_s: 10.0
  # EKF: a current of at most this C-rate (either sign) is light load (ground idle) [1/h]; range [0, 10]
  light_load_c: 0.25
  # process noise variance of SoC [1^2 per q_ref_dt_s]; range [0, 1]
  q_soc: 1e-09
  # process noise variance of V_d [V^2 per q_ref_dt_s]; range [0, 1]
  q_vd: 1e-06
  # measurement noise variance of V_batt [V^2]; range (0, 100]
  r_v2: 0.01
  # sample time Q is specified for [s]; range (0, 10]
  q_ref_dt_s: 0.01
  # a gap longer than this is integrated but flagged (counted) [s]; range (0, 3600]
  max_dt_s: 5.0
  # ekf_health: process noise of V_d once the capacity gate is open (low, so V_d cannot soak up the slow OCV mismatch that tells the capacity) [V^2 per q_ref_dt_s]; range [0, 1]
  health_q_vd: 1e-09
  # ekf_health: random walk of the resistance scale rho once the capacity gate is open (before it: r_scale_q, as the default ekf) [1/s]; range [0, 1]
  health_q_r_scale: 1e-08
  # ekf_health: random walk of kappa = C_T0 / C_T (inverse relative capacity) [1/s]; range [0, 1]
  health_q_capacity: 1e-09
  # ekf_health: prior std of kappa (capacity within about +-10 %); range (0, 2]
  health_initial_capacity_std: 0.1
  # ekf: learn the pack resistance in flight (a third state, the scale rho of R_int and R_d; core/ekf_adaptive.py); range [-inf, inf]
  adapt_resistance: true
  # ekf with adapt_resistance: prior std of the resistance scale rho; range (0, 10]
  initial_r_scale_std: 1.0
  # ekf with adapt_resistance: random walk of rho [1/s]; range [0, 1]
  r_scale_q: 1e-06
  # ekf with adapt_resistance: lower bound of rho; range (0, 1]
  r_scale_min: 0.2
  # ekf with adapt_resistance: upper bound of rho; range [1, 100]
  r_scale_max: 5.0
  # ekf with adapt_resistance: rho is held while the SoC standard deviation is above this (the SoC is found first); range (0, 1]
  adapt_soc_std_gate: 0.1
  # ekf with adapt_resistance: the RC model's error after a current change, as a multiple of the modelled sag of that change (rho (R_int + R_d) times the block current minus its mean over R_d C_d), added to the measurement std while the change settles: a take-off's sag teaches rho and V_d, not the SoC (0: off, the default; 1.5 helps the real DJI flights and hurts the PyBaMM high-resistance pack, see README); range [0, 100]
  transient_noise: 0.0
  # ekf with adapt_resistance: at a current step between blocks the SoC learns as if the block's voltage were uncertain by this many times the shift one reading of V/I skew makes (rho (R_int + R_d) times the step over the block's samples); rho and V_d as if by that shift once (0: off); range [0, 100]
  adapt_step_sigmas: 4.0
  # ekf with adapt_resistance: measure the capacity in flight from the OCV-derived SoC drop against the charge counted between two windows at comparable load (core/capacity_evidence.py), for the model predictor's capacity and bounds only, where its std is below capacity_rel_std (off: it does not bring the aged PyBaMM packs within 3 % by the flight's midpoint, see README); range [-inf, inf]
  capacity_evidence: false
  # ekf with adapt_resistance, an initial SoC that came measured (its std at most adapt_soc_std_gate): the SoC learns from a block as if its voltage were uncertain by this many times what the resistance's own uncertainty can do (rho's std times (R_int + R_d) times the block's or the next reading's current): while rho is unknown (the take-off) the sag teaches rho and V_d, not the SoC; once it is learnt the term vanishes; and the ground idle before the first load, whose voltage that SoC was read off, does not correct the SoC (0: both off); range [0, 100]
  adapt_unknown_r_sigmas: 1.0
  # ekf with adapt_resistance: the correction runs on block means of V and I over this long (0: every sample) [s]; range [0, 60]
  adapt_block_s: 1.0
  # a pack voltage below this per cell is not a measurement (dropout, wrong cell count): skipped and counted [V]; range [0.5, 4.5]
  min_v_per_cell: 2.0
  # a pack voltage more than this per cell above full charge is not a measurement (3.4e38 sentinel, 65.535 V): skipped and counted [V]; range [0.0, 2.0]
  max_v_above_full_per_cell: 0.3
  # a current above this many times capacity_ah (either sign) is not a measurement (1e6 A, wrong units): skipped and counted [1/h]; range [1.0, 1000.0]
  max_c_rate: 50.0
  # innovation gate: a sample whose normalised squared innovation y^2/S exceeds this is skipped and counted (50: 7 sigma; the model's own mismatch reaches about 6); range [1.0, 1000000000000.0]
  gate_chi2: 50.0
  # samples failing the gate for this long (at least 3) mean the model, not the sample, is wrong (pack swap, sustained sag): the filter is widened and said so [s]; range [0.0, 3600.0]
  gate_reset_s: 2.0
  # a current that jumps (by 15 % and 3 typical steps) while the voltage does not follow, and reverts at the next sample, is undone and counted (current_spike): a one-sample dropout at 1 Hz passes the innovation gate; range [-inf, inf]
  spike_hold: true
  # ekf_health: health state file (JSON: capacity, resistance, SoC and their std at its stamp) read at start and written as the flight goes (battery_estimator node; replay: --health-in/--health-out); empty: none; range [-inf, inf]
  health_state_file: ""
  # ekf_health: below this C-rate the pack is at rest (the carried SoC's check) [1/h]; range [0, 10]
  health_rest_c: 0.05

# --- WLS polynomial prognosis (eqs. 12-13, Algorithm 2) and thresholds.
prognosis:
  # order m of the prediction polynomial (eq. 12); range [1, 4]
  polynomial_order: 2
  # the predictor whose FE is the answer (flight_endurance, "primary": true): the model-based one measured best on the real flights; the WLS orders stay computed and reported; range one of 'model', 'wls1', 'wls2'
  default_predictor: model
  # t_p: samples before it are not fitted [s]; range [0, 3600]
  initial_delay_s: 30.0
  # time between predictions (paper: 60 s) [s]; range [0.1, 3600]
  update_period_s: 60.0
  # lower end of the R^2 gate [r2_min, 1]; range [0, 1]
  r2_min: 0.9
  # safety voltage threshold per cell (OCV) [V]; range [1.5, 4.5]
  svt_v_per_cell: 3.65
  # estimated SoC at which predictions become actionable; range [0, 1]
  decision_threshold_soc: 0.6
  # no crossing within this horizon: no FE [s]; range [1, 86400]
  horizon_s: 7200.0
  # WLS weights R^-1: uniform, or 1/Var(SoC) from the EKF; range one of 'uniform', 'variance'
  weighting: uniform
  # an event fires only when its condition has held this long (debounce); a single glitch never raises or clears it [s]; range [0.0, 600.0]
  event_hold_s: 2.0
  # ... and for at least this many samples [samples]; range [1, 100000]
  event_min_samples: 3
  # model predictor: relative standard deviation of the remaining time that the battery model itself adds to the bounds (a real pack's OCV, resistance and heating against the model's; 0.04: the 90 % bound holds the worst FE error from the midpoint on the PyBaMM packs, 6.1 %); range [0.0, 0.5]
  model_rel_std: 0.04
