# prognosis: WLS flight-endurance prognosis and threshold events from battery_estimate
#
# Every parameter of the node with its meaning, unit, allowed range and default
# (the value below). The same ranges are in the node's ParameterDescriptors, so a
# bad value is refused at start-up and at run time with the reason.
#   ros2 run uav_prognosis prognosis --ros-args --params-file config/prognosis.yaml
# Keyed /** (any node name, any namespace): it still applies under -r __ns:=/uav1 or a renamed node.
# Generated from uav_prognosis/nodes/specs.py: python -m uav_prognosis.param_files --write
#
# battery.* maps the SVT and end of discharge (volts per cell) to SoC through the OCV.
# prognosis.polynomial_order is published on flight_endurance / remaining_mission_time;
# prognosis.additional_orders only on ~/prediction. Changes at run time keep the fit
# when its inputs (order, initial delay) are unchanged, otherwise it restarts.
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
    prognosis:
      # order m of the prediction polynomial (eq. 12); unit: -; range: [1, 4]; default: 2
      polynomial_order: 2
      # the predictor whose FE is the answer (flight_endurance, "primary": true): the model-based one measured best on the real flights; the WLS orders stay computed and reported; unit: -; range: one of 'model', 'wls1', 'wls2'; default: "model"
      default_predictor: "model"
      # t_p: samples before it are not fitted; unit: s; range: [0, 3600]; default: 30.0
      initial_delay_s: 30.0
      # time between predictions (paper: 60 s); unit: s; range: [0.1, 3600]; default: 60.0
      update_period_s: 60.0
      # lower end of the R^2 gate [r2_min, 1]; unit: -; range: [0, 1]; default: 0.9
      r2_min: 0.9
      # safety voltage threshold per cell (OCV); unit: V; range: [1.5, 4.5]; default: 3.65
      svt_v_per_cell: 3.65
      # estimated SoC at which predictions become actionable; unit: -; range: [0, 1]; default: 0.6
      decision_threshold_soc: 0.6
      # no crossing within this horizon: no FE; unit: s; range: [1, 86400]; default: 7200.0
      horizon_s: 7200.0
      # an event fires only when its condition has held this long (debounce); a single glitch never raises or clears it; unit: s; range: [0.0, 600.0]; default: 2.0
      event_hold_s: 2.0
      # ... and for at least this many samples; unit: samples; range: [1, 100000]; default: 3
      event_min_samples: 3
      # model predictor: relative standard deviation of the remaining time that the battery model itself adds to the bounds (a real pack's OCV, resistance and heating against the model's; 0.04: the 90 % bound holds the worst FE error from the midpoint on the PyBaMM packs, 6.1 %); unit: -; range: [0.0, 0.5]; default: 0.04
      model_rel_std: 0.04
      # further polynomial orders fitted and published on ~/prediction only; unit: -; range: each in [1, 4]; default: [1]
      additional_orders: [1]
    model:
      # also run the model-based predictor (battery model under the recent average power, core/model_predictor.py) and publish it on ~/prediction (method model); unit: -; default: false
      enabled: false
      # SoC standard deviation the model's bounds assume (battery_estimate has no variance); unit: -; range: (0.0, 0.5]; default: 0.02
      soc_std: 0.02
      # relative standard deviation of battery_estimate.capacity for the model's bounds; unit: -; range: [0.0, 0.5]; default: 0.03
      capacity_std_rel: 0.03
    # a stamp this much older than the last one restarts the prognosis; unit: s; range: (0.0, 86400.0]; default: 1.0
    time_jump_reset_s: 1.0
    # a stamp more than this later than the last one is a clock-source switch or a gap: the prognosis time line continues across it, the gap is not counted; unit: s; range: [1.0, 10000000000.0]; default: 60.0
    clock_switch_s: 60.0
    # estimates that must follow a jump back (or unset stamps in a row) before it is believed; unit: samples; range: [1, 1000]; default: 3
    stamp_confirm_samples: 3
    # an SoC change this large from the last used estimate is held as suspect (skipped) unless it lasts prognosis.event_hold_s and prognosis.event_min_samples; a lasting rise (a new pack) restarts the prognosis; unit: -; range: (0.0, 1.0]; default: 0.1
    soc_jump_reset: 0.1
    # diagnostics level WARN when the RMT falls below this; unit: s; range: [0.0, 86400.0]; default: 120.0
    rmt_warn_s: 120.0
    # wall-clock period of /diagnostics besides each update; 0 = only at updates; unit: s; range: [0.0, 3600.0]; default: 1.0
    diagnostics_period_s: 1.0
    # diagnostics hardware_id; '' = the node's namespace; unit: -; default: ""
    hardware_id: ""
    # between predictions, remaining_mission_time counts the last FE down this often (seconds of the estimates' time line); 0 = only at predictions; unit: s; range: [0.0, 3600.0]; default: 1.0
    rmt_period_s: 1.0
    # also publish uav_prognosis_msgs types (~/prediction_msg, prognosis_event_msg, ~/health_msg): auto = when the package is importable; unit: -; range: one of 'auto', 'on', 'off'; default: "auto"; read-only at run time
    typed_outputs: "auto"
    # battery_estimate subscription: reliable; best_effort (any publisher, may lose under load); transient_local (also gets battery_estimator's recent history on connecting); unit: -; range: one of 'reliable', 'best_effort', 'transient_local'; default: "reliable"; read-only at run time
    input_qos: "reliable"
    # depth of the battery_estimate subscription; unit: messages; range: [1, 100000]; default: 1000; read-only at run time
    input_queue_depth: 1000
    diagnostics:
      # /diagnostics STALE when no battery_estimate arrived for this long (wall clock); unit: s; range: (0.0, 3600.0]; default: 5.0
      stale_s: 5.0
