# battery_estimator: SoC estimation (EKF or Coulomb counting) from BatteryState
#
# Every parameter of the node with its meaning, unit, allowed range and default
# (the value below). The same ranges are in the node's ParameterDescriptors, so a
# bad value is refused at start-up and at run time with the reason.
#   ros2 run uav_prognosis battery_estimator --ros-args --params-file config/battery_estimator.yaml
# Keyed /** (any node name, any namespace): it still applies under -r __ns:=/uav1 or a renamed node.
# Generated from uav_prognosis/nodes/specs.py: python -m uav_prognosis.param_files --write
#
# battery.* is the model the estimator believes (not the simulated truth).
# Any parameter may change at run time: the estimator is rebuilt carrying its state
# (estimator.initial_soc then applies at the next restart: a jump back in time).
/**:
  ros__parameters:
    battery:
      # cells in series (paper: 4S); unit: -; range: [1, 24]; default: 4
      cells: 4
      # C_0, capacity of the new pack; unit: Ah; range: (0, 1000]; default: 11.0
      capacity_ah: 11.0
      # state of health, C_T = C_0 * SoH (eq. 4); unit: -; range: (0, 1]; default: 1.0
      soh: 1.0
      # pack ohmic resistance R_int (4 x 8 mOhm); unit: ohm; range: [0, 10]; default: 0.032
      r_int_ohm: 0.032
      # pack RC-pair resistance R_d (4 x 5 mOhm); unit: ohm; range: (0, 10]; default: 0.02
      r_d_ohm: 0.02
      # pack RC-pair capacitance C_d (tau = R_d C_d = 30 s); unit: F; range: (0, 10000000.0]; default: 1500.0
      c_d_f: 1500.0
      # per-cell OCV polynomial lambda_0..lambda_n (eq. 3); unit: V; default: the value below
      ocv_lambdas: [2.9664119335059955, -25.36695229871353, 77.26265715652019, -137.03074363261146, 167.97784086046474, -112.43980350790062, 30.802699375251986]
      # per-cell coefficient of SoC*ln(SoC) (eq. 3 has 1.0); unit: V; range: [-1000.0, 1000.0]; default: -11.12154293993541
      ocv_lambda_ln: -11.12154293993541
      # how far a real pack's OCV may be from this curve, per cell (chemistry presets: lipo/liion fitted 0.01, lihv not fitted 0.04); ekf_health adapts the capacity only once the charge counted carries an OCV change well above it; unit: V; range: [0, 1]; default: 0.01
      ocv_error_v: 0.01
      # prior relative standard deviation of the usable capacity C_T = capacity_ah * soh below it (above it: capacity_rel_std_above): how far the real pack may be from it. 0.12 for a capacity that is only the label: packs flown until 80 % of it hold 80-100 % (RMS about the label 0.116); the Mini 2's gauge counts -12 %. `fit` writes 0.03 with the capacity it measures; a capacity_ah or soh given again later without it (replay --capacity-ah, -p, ros2 param set) is a label again: 0.12. The estimators that do not learn the capacity (ekf, coulomb) carry it as a considered parameter: their SoC's sensitivity to it and the model predictor's FE bounds, never their gain or SoC; ekf_health uses its own capacity posterior instead (prior: estimator.health_initial_capacity_std); unit: -; range: [0.0, 0.5]; default: 0.12
      capacity_rel_std: 0.12
      # the same prior's relative standard deviation on the side above C_T (capacity_rel_std is then the side below: a split normal with its mode at C_T): packs fade, few hold more than their label (a new cell's tolerance, a few per cent at a UAV's 1-3 C), so the FE bounds' upper side narrows and the lower one stays. At most capacity_rel_std (a measured capacity, 0.03, stays symmetric). In the graph it acts in the prognosis node (its model predictor's upper side; the std below comes with battery_model_state) and, with estimator.capacity_evidence, in battery_estimator; unit: -; range: [0.0, 0.5]; default: 0.04
      capacity_rel_std_above: 0.04
      # full-charge voltage per cell (Li-Po 4.20 V); unit: V; range: [2.0, 5.0]; default: 4.2
      v_full_per_cell: 4.2
      # end of discharge per cell (paper: 12 V for 4S); unit: V; range: [1.5, 4.5]; default: 3.0
      v_eod_per_cell: 3.0
      # Arrhenius temperature coefficient E_a/R of R_int and R_d: R(T) = R * exp(k (1/T - 1/T_ref)); 0 = no temperature dependence (fitted on the DJI flights: 2307 K, leave-one-flight-out 2151-2807 K; bench/fit_resistance_temperature.py); unit: K; range: [0, 20000]; default: 2350.0
      r_temp_coeff_k: 2350.0
      # temperature at which r_int_ohm and r_d_ohm hold; unit: degC; range: [-40, 80]; default: 25.0
      r_ref_temp_c: 25.0
    estimator:
      # estimator used downstream (ekf_health: EKF that also estimates R_int and capacity); unit: -; range: one of 'ekf', 'coulomb', 'ekf_health'; default: "ekf"
      kind: "ekf"
      # covariance profile; custom uses the q_/r_ values below; unit: -; range: one of 'default', 'paper', 'custom'; default: "default"
      profile: "default"
      # SoC the estimator believes at the first sample; unit: -; range: [0, 1]; default: 1.0
      initial_soc: 1.0
      # EKF initial SoC standard deviation; unit: -; range: (0, 1]; default: 0.3
      initial_soc_std: 0.3
      # EKF initial V_d standard deviation; unit: V; range: (0, 10]; default: 0.05
      initial_vd_std_v: 0.05
      # EKF: a start that may not be at rest (a pack loaded moments ago): the light-load samples from the first (light_load_c, for at least unrested_rest_s) are fitted with the RC pair's own relaxation; a polarisation decaying there (3 standard deviations) sets the SoC from the relaxed voltage at the first load; a rested pack, or a shorter idle, changes nothing; unit: -; default: true
      unrested_start: true
      # EKF: how long the input must stay at light load from its first sample for the unrested start (unrested_start) to be read from it (at least 5 distinct readings); unit: s; range: (0, 3600]; default: 10.0
      unrested_rest_s: 10.0
      # EKF: a current of at most this C-rate (either sign) is light load (ground idle); unit: 1/h; range: [0, 10]; default: 0.25
      light_load_c: 0.25
      # process noise variance of SoC; unit: 1^2 per q_ref_dt_s; range: [0, 1]; default: 1.0e-09
      q_soc: 1.0e-09
      # process noise variance of V_d; unit: V^2 per q_ref_dt_s; range: [0, 1]; default: 1.0e-06
      q_vd: 1.0e-06
      # measurement noise variance of V_batt; unit: V^2; range: (0, 100]; default: 0.01
      r_v2: 0.01
      # sample time Q is specified for; unit: s; range: (0, 10]; default: 0.01
      q_ref_dt_s: 0.01
      # a gap longer than this is integrated but flagged (counted); unit: s; range: (0, 3600]; default: 5.0
      max_dt_s: 5.0
      # ekf_health: process noise of V_d once the capacity gate is open (low, so V_d cannot soak up the slow OCV mismatch that tells the capacity); unit: V^2 per q_ref_dt_s; range: [0, 1]; default: 1.0e-09
      health_q_vd: 1.0e-09
      # ekf_health: random walk of the resistance scale rho once the capacity gate is open (before it: r_scale_q, as the default ekf); unit: 1/s; range: [0, 1]; default: 1.0e-08
      health_q_r_scale: 1.0e-08
      # ekf_health: random walk of kappa = C_T0 / C_T (inverse relative capacity); unit: 1/s; range: [0, 1]; default: 1.0e-09
      health_q_capacity: 1.0e-09
      # ekf_health: prior std of kappa (capacity within about +-10 %); unit: -; range: (0, 2]; default: 0.1
      health_initial_capacity_std: 0.1
      # ekf: learn the pack resistance in flight (a third state, the scale rho of R_int and R_d; core/ekf_adaptive.py); unit: -; default: true
      adapt_resistance: true
      # ekf with adapt_resistance: prior std of the resistance scale rho; unit: -; range: (0, 10]; default: 1.0
      initial_r_scale_std: 1.0
      # ekf with adapt_resistance: random walk of rho; unit: 1/s; range: [0, 1]; default: 1.0e-06
      r_scale_q: 1.0e-06
      # ekf with adapt_resistance: lower bound of rho; unit: -; range: (0, 1]; default: 0.2
      r_scale_min: 0.2
      # ekf with adapt_resistance: upper bound of rho; unit: -; range: [1, 100]; default: 5.0
      r_scale_max: 5.0
      # ekf with adapt_resistance: rho is held while the SoC standard deviation is above this (the SoC is found first); unit: -; range: (0, 1]; default: 0.1
      adapt_soc_std_gate: 0.1
      # ekf with adapt_resistance: the RC model's error after a current change, as a multiple of the modelled sag of that change (rho (R_int + R_d) times the block current minus its mean over R_d C_d), added to the measurement std while the change settles: a take-off's sag teaches rho and V_d, not the SoC (0: off, the default; 1.5 helps the real DJI flights and hurts the PyBaMM high-resistance pack, see README); unit: -; range: [0, 100]; default: 0.0
      transient_noise: 0.0
      # ekf with adapt_resistance: at a current step between blocks the SoC learns as if the block's voltage were uncertain by this many times the shift one reading of V/I skew makes (rho (R_int + R_d) times the step over the block's samples); rho and V_d as if by that shift once (0: off); unit: -; range: [0, 100]; default: 4.0
      adapt_step_sigmas: 4.0
      # ekf with adapt_resistance: measure the capacity in flight from the OCV-derived SoC drop against the charge counted between two windows at comparable load (core/capacity_evidence.py), for the model predictor's capacity and bounds only, where its std is below capacity_rel_std (off: it does not bring the aged PyBaMM packs within 3 % by the flight's midpoint, see README); unit: -; default: false
      capacity_evidence: false
      # ekf with adapt_resistance, an initial SoC that came measured (its std at most adapt_soc_std_gate): the SoC learns from a block as if its voltage were uncertain by this many times what the resistance's own uncertainty can do (rho's std times (R_int + R_d) times the block's or the next reading's current): while rho is unknown (the take-off) the sag teaches rho and V_d, not the SoC; once it is learnt the term vanishes; and the ground idle before the first load, whose voltage that SoC was read off, does not correct the SoC (0: both off); unit: -; range: [0, 100]; default: 1.0
      adapt_unknown_r_sigmas: 1.0
      # ekf with adapt_resistance: the correction runs on block means of V and I over this long (0: every sample); unit: s; range: [0, 60]; default: 1.0
      adapt_block_s: 1.0
      # a pack voltage below this per cell is not a measurement (dropout, wrong cell count): skipped and counted; unit: V; range: [0.5, 4.5]; default: 2.0
      min_v_per_cell: 2.0
      # a pack voltage more than this per cell above full charge is not a measurement (3.4e38 sentinel, 65.535 V): skipped and counted; unit: V; range: [0.0, 2.0]; default: 0.3
      max_v_above_full_per_cell: 0.3
      # a current above this many times capacity_ah (either sign) is not a measurement (1e6 A, wrong units): skipped and counted; unit: 1/h; range: [1.0, 1000.0]; default: 50.0
      max_c_rate: 50.0
      # innovation gate: a sample whose normalised squared innovation y^2/S exceeds this is skipped and counted (50: 7 sigma; the model's own mismatch reaches about 6); unit: -; range: [1.0, 1000000000000.0]; default: 50.0
      gate_chi2: 50.0
      # samples failing the gate for this long (at least 3) mean the model, not the sample, is wrong (pack swap, sustained sag): the filter is widened and said so; unit: s; range: [0.0, 3600.0]; default: 2.0
      gate_reset_s: 2.0
      # a current that jumps (by 15 % and 3 typical steps) while the voltage does not follow, and reverts at the next sample, is undone and counted (current_spike): a one-sample dropout at 1 Hz passes the innovation gate; unit: -; default: true
      spike_hold: true
      # ekf_health: health state file (JSON: capacity, resistance, SoC and their std at its stamp) read at start and written as the flight goes (battery_estimator node; replay: --health-in/--health-out); empty: none; unit: -; default: ""
      health_state_file: ""
      # ekf_health: below this C-rate the pack is at rest (the carried SoC's check); unit: 1/h; range: [0, 10]; default: 0.05
      health_rest_c: 0.05
    # treat present = false as present (for drivers that leave the field unset); unit: -; default: false
    ignore_present: false
    # a stamp this much older than the last one (a bag restarted) resets the estimator; smaller steps back and duplicates are skipped; unit: s; range: (0.0, 86400.0]; default: 1.0
    time_jump_reset_s: 1.0
    # a jump up of V + R_int I this large (per cell) that persists means a new pack; unit: V; range: [0.05, 5.0]; default: 0.3
    pack_swap_v_per_cell: 0.3
    # consecutive samples above pack_swap_v_per_cell before the SoC is re-initialised from the voltage; unit: samples; range: [1, 1000]; default: 3
    pack_swap_samples: 3
    # a stamp more than this later than the last one is a clock-source switch (ArduPilot: boot time -> GPS time) or a gap: the time base continues one sample period on, the gap is not integrated (taken back if the next stamps continue the old time base); unit: s; range: [1.0, 10000000000.0]; default: 60.0
    clock_switch_s: 60.0
    # samples that must follow a jump back (or unset stamps in a row before the node clock is used) before it is believed; until then they are skipped, so one bad stamp changes nothing; unit: samples; range: [1, 1000]; default: 3
    stamp_confirm_samples: 3
    # the jump up of V + R_int I must also hold this long (besides pack_swap_samples in a row); unit: s; range: [0.0, 600.0]; default: 1.0
    pack_swap_hold_s: 1.0
    # wall-clock period of the input status on /diagnostics; 0 = none; unit: s; range: [0.0, 3600.0]; default: 1.0; read-only at run time
    diagnostics_period_s: 1.0
    # also publish uav_prognosis_msgs types (~/prediction_msg, prognosis_event_msg, ~/health_msg): auto = when the package is importable; unit: -; range: one of 'auto', 'on', 'off'; default: "auto"; read-only at run time
    typed_outputs: "auto"
    # depth of the best-effort battery_state subscription; unit: messages; range: [1, 100000]; default: 100; read-only at run time
    input_queue_depth: 100
    # history of the reliable, TRANSIENT_LOCAL battery_estimate publisher: a subscriber that connects late and asks for TRANSIENT_LOCAL gets this many recent estimates; unit: messages; range: [1, 100000]; default: 1000; read-only at run time
    output_qos_depth: 1000
    input:
      # battery_state: sensor_msgs/BatteryState on battery_state (sim, MAVROS mavros/battery, ArduPilot ap/battery: remap); px4_battery_status: px4_msgs/BatteryStatus on fmu/out/battery_status and fmu/out/battery_status_v1 (needs px4_msgs); unit: -; range: one of 'battery_state', 'px4_battery_status'; default: "battery_state"; read-only at run time
      type: "battery_state"
    pack:
      # what tells packs apart on a shared topic: auto = MAVROS location 'id<N>' -> N, else header.frame_id (ArduPilot instance '0', '1'; PX4 id); none = one pack; unit: -; range: one of 'auto', 'frame_id', 'location', 'none'; default: "auto"; read-only at run time
      key: "auto"
      # the pack id to estimate ('' = the first pack seen); other packs are ignored unless pack.mode is per_pack; unit: -; default: ""; read-only at run time
      select: ""
      # select: one estimator for the selected pack; per_pack: one estimator per pack id, published on pack_<id>/battery_estimate (the selected one also on battery_estimate); unit: -; range: one of 'select', 'per_pack'; default: "select"; read-only at run time
      mode: "select"
    pack_check:
      # check volts per cell, the reported cell count and design_capacity against battery.*; a mismatch is a diagnostics ERROR; unit: -; default: true
      enabled: true
      # relative difference of the message's design_capacity from battery.capacity_ah that is a mismatch; unit: -; range: (0.0, 10.0]; default: 0.25
      capacity_tolerance: 0.25
      # publish no estimate while the pack does not match the configuration; unit: -; default: true
      withhold: true
    diagnostics:
      # /diagnostics STALE when the selected pack's last sample is older than this; unit: s; range: (0.0, 3600.0]; default: 5.0
      stale_s: 5.0
      # /diagnostics WARN when the input rate (last 10 s) falls below this; unit: Hz; range: [0.0, 10000.0]; default: 0.5
      min_rate_hz: 0.5
