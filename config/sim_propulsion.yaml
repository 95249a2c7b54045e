# sim_propulsion: the paper's hexarotor mission simulator publishing BatteryState
#
# Every parameter of the node with its meaning, unit, allowed range and default
# (the value below). The same ranges are in the node's ParameterDescriptors, so a
# bad value is refused at start-up and at run time with the reason.
#   ros2 run uav_prognosis sim_propulsion --ros-args --params-file config/sim_propulsion.yaml
# Keyed /** (any node name, any namespace): it still applies under -r __ns:=/uav1 or a renamed node.
# Generated from uav_prognosis/nodes/specs.py: python -m uav_prognosis.param_files --write
#
# The mission (core: uav_prognosis.core.mission.simulate_mission) is computed at start-up
# from the battery/vehicle/mission/noise/truth parameters and the seed, then published
# sample by sample: the same seed gives the same samples as `uav-prognosis simulate`.
/**:
  ros__parameters:
    battery:
      # cells in series (paper: 4S); unit: -; range: [1, 24]; default: 4; read-only at run time
      cells: 4
      # C_0, capacity of the new pack; unit: Ah; range: (0, 1000]; default: 11.0; read-only at run time
      capacity_ah: 11.0
      # state of health, C_T = C_0 * SoH (eq. 4); unit: -; range: (0, 1]; default: 1.0; read-only at run time
      soh: 1.0
      # pack ohmic resistance R_int (4 x 8 mOhm); unit: ohm; range: [0, 10]; default: 0.032; read-only at run time
      r_int_ohm: 0.032
      # pack RC-pair resistance R_d (4 x 5 mOhm); unit: ohm; range: (0, 10]; default: 0.02; read-only at run time
      r_d_ohm: 0.02
      # pack RC-pair capacitance C_d (tau = R_d C_d = 30 s); unit: F; range: (0, 10000000.0]; default: 1500.0; read-only at run time
      c_d_f: 1500.0
      # per-cell OCV polynomial lambda_0..lambda_n (eq. 3); unit: V; default: the value below; read-only at run time
      ocv_lambdas: [2.9664119335059955, -25.36695229871353, 77.26265715652019, -137.03074363261146, 167.97784086046474, -112.43980350790062, 30.802699375251986]
      # per-cell coefficient of SoC*ln(SoC) (eq. 3 has 1.0); unit: V; range: [-1000.0, 1000.0]; default: -11.12154293993541; read-only at run time
      ocv_lambda_ln: -11.12154293993541
      # how far a real pack's OCV may be from this curve, per cell (chemistry presets: lipo/liion fitted 0.01, lihv not fitted 0.04); ekf_health adapts the capacity only once the charge counted carries an OCV change well above it; unit: V; range: [0, 1]; default: 0.01; read-only at run time
      ocv_error_v: 0.01
      # prior relative standard deviation of the usable capacity C_T = capacity_ah * soh below it (above it: capacity_rel_std_above): how far the real pack may be from it. 0.12 for a capacity that is only the label: packs flown until 80 % of it hold 80-100 % (RMS about the label 0.116); the Mini 2's gauge counts -12 %. `fit` writes 0.03 with the capacity it measures; a capacity_ah or soh given again later without it (replay --capacity-ah, -p, ros2 param set) is a label again: 0.12. The estimators that do not learn the capacity (ekf, coulomb) carry it as a considered parameter: their SoC's sensitivity to it and the model predictor's FE bounds, never their gain or SoC; ekf_health uses its own capacity posterior instead (prior: estimator.health_initial_capacity_std); unit: -; range: [0.0, 0.5]; default: 0.12; read-only at run time
      capacity_rel_std: 0.12
      # the same prior's relative standard deviation on the side above C_T (capacity_rel_std is then the side below: a split normal with its mode at C_T): packs fade, few hold more than their label (a new cell's tolerance, a few per cent at a UAV's 1-3 C), so the FE bounds' upper side narrows and the lower one stays. At most capacity_rel_std (a measured capacity, 0.03, stays symmetric). In the graph it acts in the prognosis node (its model predictor's upper side; the std below comes with battery_model_state) and, with estimator.capacity_evidence, in battery_estimator; unit: -; range: [0.0, 0.5]; default: 0.04; read-only at run time
      capacity_rel_std_above: 0.04
      # full-charge voltage per cell (Li-Po 4.20 V); unit: V; range: [2.0, 5.0]; default: 4.2; read-only at run time
      v_full_per_cell: 4.2
      # end of discharge per cell (paper: 12 V for 4S); unit: V; range: [1.5, 4.5]; default: 3.0; read-only at run time
      v_eod_per_cell: 3.0
      # Arrhenius temperature coefficient E_a/R of R_int and R_d: R(T) = R * exp(k (1/T - 1/T_ref)); 0 = no temperature dependence (fitted on the DJI flights: 2307 K, leave-one-flight-out 2151-2807 K; bench/fit_resistance_temperature.py); unit: K; range: [0, 20000]; default: 2350.0; read-only at run time
      r_temp_coeff_k: 2350.0
      # temperature at which r_int_ohm and r_d_ohm hold; unit: degC; range: [-40, 80]; default: 25.0; read-only at run time
      r_ref_temp_c: 25.0
    vehicle:
      # take-off mass incl. battery and payload; unit: kg; range: (0, 100]; default: 3.0; read-only at run time
      mass_kg: 3.0
      # extra payload added to mass_kg; unit: kg; range: [0, 100]; default: 0.0; read-only at run time
      payload_kg: 0.0
      # number of rotors (hexarotor: 6); unit: -; range: [1, 16]; default: 6; read-only at run time
      rotors: 6
      # rotor thrust T = k_thrust w^2; unit: N s^2/rad^2; range: (0, 1]; default: 1.2e-05; read-only at run time
      k_thrust: 1.2e-05
      # rotor drag torque d w^2 (the paper's d); unit: N m s^2/rad^2; range: (0, 1]; default: 1.8e-07; read-only at run time
      k_drag_torque: 1.8e-07
      # motor velocity constant; unit: rpm/V; range: (0, 100000.0]; default: 700.0; read-only at run time
      motor_kv_rpm_per_v: 700.0
      # equivalent winding resistance R (eq. 5); unit: ohm; range: [0, 10]; default: 0.12; read-only at run time
      motor_r_ohm: 0.12
      # rotor + propeller inertia J_TP; unit: kg m^2; range: (0, 1]; default: 6.0e-05; read-only at run time
      motor_j_kgm2: 6.0e-05
      # viscous damping D_f; unit: N m s/rad; range: [0, 1]; default: 2.0e-06; read-only at run time
      motor_damping_nms: 2.0e-06
      # friction torque T_fric; unit: N m; range: [0, 10]; default: 0.004; read-only at run time
      motor_friction_nm: 0.004
      # ESC power efficiency; unit: -; range: (0, 1]; default: 0.95; read-only at run time
      esc_efficiency: 0.95
      # C_d * frontal area of the airframe; unit: m^2; range: [0, 100]; default: 0.05; read-only at run time
      drag_area_m2: 0.05
      # air density; unit: kg/m^3; range: [0.5, 1.5]; default: 1.225; read-only at run time
      air_density_kgm3: 1.225
      # constant avionics/payload electrical power; unit: W; range: [0, 5000]; default: 10.0; read-only at run time
      avionics_w: 10.0
    mission:
      # cruise altitude; unit: m; range: (0, 1000]; default: 20.0; read-only at run time
      altitude_m: 20.0
      # take-off climb rate; unit: m/s; range: (0, 20]; default: 2.0; read-only at run time
      climb_rate_mps: 2.0
      # circle radius (pi r^2 = 785,400 m^2); unit: m; range: [1, 10000]; default: 500.0; read-only at run time
      radius_m: 500.0
      # cyclic cruise speeds, one per segment; unit: m/s; range: each in [0, 60]; default: the value below; read-only at run time
      speed_profile_mps: [8.0, 11.0, 6.0, 10.0, 12.0, 7.0]
      # duration of each speed segment; unit: s; range: [1, 3600]; default: 60.0; read-only at run time
      segment_s: 60.0
      # tangential acceleration between speeds; unit: m/s^2; range: (0, 10]; default: 0.8; read-only at run time
      accel_mps2: 0.8
      # sensor rate (paper: Ts = 10 ms); unit: Hz; range: (0, 1000]; default: 100.0; read-only at run time
      sample_rate_hz: 100.0
      # end the flight when the truth reaches the SVT or EoD; unit: -; range: one of 'svt', 'eod'; default: "svt"; read-only at run time
      stop: "svt"
      # flight continues this long past the stop condition; unit: s; range: [0, 3600]; default: 20.0; read-only at run time
      extra_time_s: 20.0
      # hard limit on the flight duration; unit: s; range: [10, 86400]; default: 7200.0; read-only at run time
      max_time_s: 7200.0
    noise:
      # add noise to the measured voltage and current; unit: -; default: true; read-only at run time
      enabled: true
      # pack voltage noise (white, Gaussian); unit: V; range: [0, 10]; default: 0.05; read-only at run time
      voltage_std_v: 0.05
      # current noise (white, Gaussian); unit: A; range: [0, 100]; default: 0.3; read-only at run time
      current_std_a: 0.3
      # constant current-sensor bias; unit: A; range: [-100, 100]; default: 0.0; read-only at run time
      current_bias_a: 0.0
    prognosis:
      # safety voltage threshold per cell (OCV); unit: V; range: [1.5, 4.5]; default: 3.65; read-only at run time
      svt_v_per_cell: 3.65
    truth:
      # true state of health of the simulated pack (the estimator does not know it); unit: -; range: (0, 1]; default: 1.0; read-only at run time
      soh: 1.0
      # true factor on the pack resistances (the estimator does not know it); unit: -; range: (0, 10]; default: 1.0; read-only at run time
      resistance_scale: 1.0
      # SoC the simulated pack starts at (the estimator still believes estimator.initial_soc); unit: -; range: (0, 1]; default: 1.0; read-only at run time
      initial_soc: 1.0
      # the simulated pack: ecm = the built-in equivalent circuit, pybamm = a PyBaMM cell model (extra 'pybamm'; truth.soh / truth.resistance_scale / truth.initial_soc apply through its degradation parameters); unit: -; range: one of 'ecm', 'pybamm'; default: "ecm"; read-only at run time
      model: "ecm"
    truth.pybamm:
      # PyBaMM parameter set; unit: -; range: one of 'Ai2020', 'Marquis2019', 'Chen2020'; default: "Ai2020"; read-only at run time
      parameter_set: "Ai2020"
      # PyBaMM model; unit: -; range: one of 'SPMe', 'DFN'; default: "SPMe"; read-only at run time
      model: "SPMe"
      # ambient temperature of the PyBaMM pack; unit: degC; range: [-30.0, 60.0]; default: 25.0; read-only at run time
      ambient_c: 25.0
      # PyBaMM pack temperature at take-off; unit: degC; range: [-30.0, 60.0]; default: 25.0; read-only at run time
      initial_c: 25.0
      # PyBaMM cells in parallel; 0 = battery.capacity_ah / the cell's nominal capacity; unit: -; range: [0, 200]; default: 0; read-only at run time
      parallel: 0
    # measurement-noise seed; unit: -; range: [0, 2147483647]; default: 0; read-only at run time
    seed: 0
    # simulated seconds per wall-clock second; 0 = as fast as the graph keeps up (paced by pace_topic, no message lost); unit: -; range: [0.0, 1000.0]; default: 1.0
    real_time_factor: 1.0
    # publish the simulation time on /clock (for use_sim_time); unit: -; default: false
    publish_clock: false
    # hold the simulation (set false to start or resume); unit: -; default: false
    paused: false
    # wall-clock period of the publishing loop and of /clock; unit: s; range: [0.001, 1.0]; default: 0.01
    clock_period_s: 0.01
    # header.frame_id of battery_state; unit: -; default: "battery"; read-only at run time
    frame_id: "battery"
    # publish as that autopilot does instead of battery_state: topic (fmu/out/battery_status[_v1], mavros/battery, ap/battery), type, stamps, 'unknown' messages first, a second pack interleaved, ArduPilot's clock switch (logs/autopilot.py); unit: -; range: one of 'battery_state', 'px4', 'px4_v1', 'mavros', 'ardupilot'; default: "battery_state"; read-only at run time
    output_style: "battery_state"
    # stamp of the first sample (seconds since the epoch); 0 = the wall clock at start; unit: s; range: [0.0, 2147483647.0]; default: 0.0; read-only at run time
    start_stamp_s: 0.0
    # BatteryState topic whose stamps acknowledge published samples (used while it has a publisher); '' = no pacing; unit: -; default: "battery_estimate"; read-only at run time
    pace_topic: "battery_estimate"
    # published samples not yet seen on pace_topic before the simulator waits (keep below the subscribers' queue depth); unit: samples; range: [1, 10000]; default: 10
    max_in_flight: 10
    # wall time without an acknowledgement after which the simulator goes on anyway; unit: s; range: [0.01, 3600.0]; default: 2.0
    pace_timeout_s: 2.0
    # start once battery_state has this many subscribers; unit: -; range: [0, 100]; default: 1; read-only at run time
    wait_for_subscribers: 1
    # and pace_topic this many subscribers besides this node; unit: -; range: [0, 100]; default: 0; read-only at run time
    wait_for_downstream: 0
    # history depth of the reliable publishers; unit: messages; range: [1, 100000]; default: 100; read-only at run time
    qos_depth: 100
