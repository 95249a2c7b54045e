"""What each node declares: its parameters (with ranges) and its topics.

Kept free of rclpy so the YAML documentation, ``--help`` and the ``stack`` command's
parameter overrides can be produced without ROS.  Topic names are relative (one
namespace per vehicle); ``~/`` names are node-private; ``/clock`` and
``/diagnostics`` are global by ROS convention.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ..core.params import TruthParams
from .params import ParamSpec, dataclass_specs, section_specs


@dataclass(frozen=True)
class NodeInfo:
    name: str
    title: str
    specs: Callable[[], list[ParamSpec]]
    topics: tuple[tuple[str, str, str, str], ...]  # (direction, name, type, meaning)
    yaml_header: str = ""

    def help_text(self) -> str:
        lines = [f"{self.name}: {self.title}", "",
                 f"usage: ros2 run uav_prognosis {self.name} [--ros-args --params-file FILE -p NAME:=VALUE "
                 "-r __ns:=/NAMESPACE]", "", "topics:"]
        for d, n, t, m in self.topics:
            lines.append(f"  {d:4} {n:26} {t:32} {m}")
        lines += ["", "parameters (see config/" + self.name + ".yaml):"]
        for s in self.specs():
            lines.append(f"  {s.name:38} {s.kind:13} {s.range_text():24} default {s.default!r}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- sim_propulsion
def sim_propulsion_specs() -> list[ParamSpec]:
    ro = True  # the mission is computed at start-up: its physics cannot change mid-flight
    return [
        *section_specs("battery", read_only=ro),
        *section_specs("vehicle", read_only=ro),
        *section_specs("mission", read_only=ro),
        *section_specs("noise", read_only=ro),
        *section_specs("prognosis", only=("svt_v_per_cell",), read_only=ro),
        *dataclass_specs(TruthParams, read_only=ro),
        ParamSpec("truth.model", "ecm", "string", read_only=ro, choices=("ecm", "pybamm"),
                  doc="the simulated pack: ecm = the built-in equivalent circuit, pybamm = a PyBaMM cell model "
                      "(extra 'pybamm'; truth.soh / truth.resistance_scale / truth.initial_soc apply through its "
                      "degradation parameters)"),
        ParamSpec("truth.pybamm.parameter_set", "Ai2020", "string", read_only=ro,
                  choices=("Ai2020", "Marquis2019", "Chen2020"), doc="PyBaMM parameter set"),
        ParamSpec("truth.pybamm.model", "SPMe", "string", read_only=ro, choices=("SPMe", "DFN"), doc="PyBaMM model"),
        ParamSpec("truth.pybamm.ambient_c", 25.0, "double", "degC", -30.0, 60.0, read_only=ro,
                  doc="ambient temperature of the PyBaMM pack"),
        ParamSpec("truth.pybamm.initial_c", 25.0, "double", "degC", -30.0, 60.0, read_only=ro,
                  doc="PyBaMM pack temperature at take-off"),
        ParamSpec("truth.pybamm.parallel", 0, "integer", "1", 0, 200, read_only=ro,
                  doc="PyBaMM cells in parallel; 0 = battery.capacity_ah / the cell's nominal capacity"),
        ParamSpec("seed", 0, "integer", "1", 0, 2**31 - 1, read_only=ro, doc="measurement-noise seed"),
        ParamSpec("real_time_factor", 1.0, "double", "1", 0.0, 1000.0,
                  doc="simulated seconds per wall-clock second; 0 = as fast as the graph keeps up "
                      "(paced by pace_topic, no message lost)"),
        ParamSpec("publish_clock", False, "bool", doc="publish the simulation time on /clock (for use_sim_time)"),
        ParamSpec("paused", False, "bool", doc="hold the simulation (set false to start or resume)"),
        ParamSpec("clock_period_s", 0.01, "double", "s", 0.001, 1.0,
                  doc="wall-clock period of the publishing loop and of /clock"),
        ParamSpec("frame_id", "battery", "string", read_only=ro, doc="header.frame_id of battery_state"),
        ParamSpec("output_style", "battery_state", "string", read_only=ro,
                  choices=("battery_state", "px4", "px4_v1", "mavros", "ardupilot"),
                  doc="publish as that autopilot does instead of battery_state: topic (fmu/out/battery_status[_v1], "
                      "mavros/battery, ap/battery), type, stamps, 'unknown' messages first, a second pack "
                      "interleaved, ArduPilot's clock switch (logs/autopilot.py)"),
        ParamSpec("start_stamp_s", 0.0, "double", "s", 0.0, float(2**31 - 1), read_only=ro,
                  doc="stamp of the first sample (seconds since the epoch); 0 = the wall clock at start"),
        ParamSpec("pace_topic", "battery_estimate", "string", read_only=ro,
                  doc="BatteryState topic whose stamps acknowledge published samples (used while it has a "
                      "publisher); '' = no pacing"),
        ParamSpec("max_in_flight", 10, "integer", "samples", 1, 10000,
                  doc="published samples not yet seen on pace_topic before the simulator waits "
                      "(keep below the subscribers' queue depth)"),
        ParamSpec("pace_timeout_s", 2.0, "double", "s", 0.01, 3600.0,
                  doc="wall time without an acknowledgement after which the simulator goes on anyway"),
        ParamSpec("wait_for_subscribers", 1, "integer", "1", 0, 100, read_only=ro,
                  doc="start once battery_state has this many subscribers"),
        ParamSpec("wait_for_downstream", 0, "integer", "1", 0, 100, read_only=ro,
                  doc="and pace_topic this many subscribers besides this node"),
        ParamSpec("qos_depth", 100, "integer", "messages", 1, 100000, read_only=ro,
                  doc="history depth of the reliable publishers"),
    ]


SIM_TOPICS = (
    ("pub", "battery_state", "sensor_msgs/BatteryState",
     "measured pack: V, A negative while discharging, cell_voltage, LIPO, sim stamps"),
    ("pub", "~/true_soc", "std_msgs/Float64", "true SoC of the simulated pack (evaluation only)"),
    ("pub", "~/true_fe", "std_msgs/Float64", "true FE [s since the first sample], latched (evaluation only)"),
    ("pub", "~/mission_status", "std_msgs/String", "JSON {state, samples_published, samples_total, ...}, latched"),
    ("pub", "/clock", "rosgraph_msgs/Clock", "simulation time, if publish_clock"),
    ("sub", "<pace_topic>", "sensor_msgs/BatteryState", "acknowledgements for pacing (default battery_estimate)"),
)


# --------------------------------------------------------------------------- battery_estimator
def battery_estimator_specs() -> list[ParamSpec]:
    return [
        *section_specs("battery"),
        *section_specs("estimator"),
        ParamSpec("ignore_present", False, "bool",
                  doc="treat present = false as present (for drivers that leave the field unset)"),
        ParamSpec("time_jump_reset_s", 1.0, "double", "s", 0.0, 86400.0, lo_open=True,
                  doc="a stamp this much older than the last one (a bag restarted) resets the estimator; "
                      "smaller steps back and duplicates are skipped"),
        ParamSpec("pack_swap_v_per_cell", 0.3, "double", "V", 0.05, 5.0,
                  doc="a jump up of V + R_int I this large (per cell) that persists means a new pack"),
        ParamSpec("pack_swap_samples", 3, "integer", "samples", 1, 1000,
                  doc="consecutive samples above pack_swap_v_per_cell before the SoC is re-initialised "
                      "from the voltage"),
        ParamSpec("input.type", "battery_state", "string", read_only=True,
                  choices=("battery_state", "px4_battery_status"),
                  doc="battery_state: sensor_msgs/BatteryState on battery_state (sim, MAVROS mavros/battery, "
                      "ArduPilot ap/battery: remap); px4_battery_status: px4_msgs/BatteryStatus on "
                      "fmu/out/battery_status and fmu/out/battery_status_v1 (needs px4_msgs)"),
        ParamSpec("pack.key", "auto", "string", read_only=True, choices=("auto", "frame_id", "location", "none"),
                  doc="what tells packs apart on a shared topic: auto = MAVROS location 'id<N>' -> N, else "
                      "header.frame_id (ArduPilot instance '0', '1'; PX4 id); none = one pack"),
        ParamSpec("pack.select", "", "string", read_only=True,
                  doc="the pack id to estimate ('' = the first pack seen); other packs are ignored "
                      "unless pack.mode is per_pack"),
        ParamSpec("pack.mode", "select", "string", read_only=True, choices=("select", "per_pack"),
                  doc="select: one estimator for the selected pack; per_pack: one estimator per pack id, "
                      "published on pack_<id>/battery_estimate (the selected one also on battery_estimate)"),
        ParamSpec("pack_check.enabled", True, "bool",
                  doc="check volts per cell, the reported cell count and design_capacity against battery.*; "
                      "a mismatch is a diagnostics ERROR"),
        ParamSpec("pack_check.capacity_tolerance", 0.25, "double", "1", 0.0, 10.0, lo_open=True,
                  doc="relative difference of the message's design_capacity from battery.capacity_ah "
                      "that is a mismatch"),
        ParamSpec("pack_check.withhold", True, "bool",
                  doc="publish no estimate while the pack does not match the configuration"),
        ParamSpec("clock_switch_s", 60.0, "double", "s", 1.0, 1.0e10,
                  doc="a stamp more than this later than the last one is a clock-source switch (ArduPilot: boot "
                      "time -> GPS time) or a gap: the time base continues one sample period on, the gap is not "
                      "integrated (taken back if the next stamps continue the old time base)"),
        ParamSpec("stamp_confirm_samples", 3, "integer", "samples", 1, 1000,
                  doc="samples that must follow a jump back (or unset stamps in a row before the node clock is "
                      "used) before it is believed; until then they are skipped, so one bad stamp changes nothing"),
        ParamSpec("pack_swap_hold_s", 1.0, "double", "s", 0.0, 600.0,
                  doc="the jump up of V + R_int I must also hold this long (besides pack_swap_samples in a row)"),
        ParamSpec("diagnostics.stale_s", 5.0, "double", "s", 0.0, 3600.0, lo_open=True,
                  doc="/diagnostics STALE when the selected pack's last sample is older than this"),
        ParamSpec("diagnostics.min_rate_hz", 0.5, "double", "Hz", 0.0, 10000.0,
                  doc="/diagnostics WARN when the input rate (last 10 s) falls below this"),
        ParamSpec("diagnostics_period_s", 1.0, "double", "s", 0.0, 3600.0, read_only=True,
                  doc="wall-clock period of the input status on /diagnostics; 0 = none"),
        TYPED_OUTPUTS,
        ParamSpec("input_queue_depth", 100, "integer", "messages", 1, 100000, read_only=True,
                  doc="depth of the best-effort battery_state subscription"),
        ParamSpec("output_qos_depth", 1000, "integer", "messages", 1, 100000, read_only=True,
                  doc="history of the reliable, TRANSIENT_LOCAL battery_estimate publisher: a subscriber "
                      "that connects late and asks for TRANSIENT_LOCAL gets this many recent estimates"),
    ]


ESTIMATOR_TOPICS = (
    ("sub", "battery_state", "sensor_msgs/BatteryState", "best effort: receives reliable and best-effort publishers"),
    ("sub", "fmu/out/battery_status[_v1]", "px4_msgs/BatteryStatus", "instead, with input.type px4_battery_status"),
    ("pub", "battery_estimate", "sensor_msgs/BatteryState",
     "percentage = SoC estimate, charge/capacity [Ah], V and I passed through, input stamp; "
     "TRANSIENT_LOCAL history output_qos_depth"),
    ("pub", "~/soc", "std_msgs/Float64", "SoC estimate, for plotting"),
    ("pub", "~/voltage_model", "std_msgs/Float64", "model terminal voltage with the posterior state [V]"),
    ("pub", "~/health", "std_msgs/String", "JSON {stamp_s, capacity_ah, capacity_std_ah, soh, r_int_ohm, "
                                           "r_int_std_ohm, r_scale}, at most 1 Hz; estimator.kind ekf_health only"),
    ("pub", "~/health_msg", "uav_prognosis_msgs/Health", "typed ~/health (typed_outputs)"),
    ("pub", "pack_<id>/battery_estimate", "sensor_msgs/BatteryState", "pack.mode per_pack: each pack's estimate "
                                                                       "(also pack_<id>/soc, voltage_model, health)"),
    ("pub", "/diagnostics", "diagnostic_msgs/DiagnosticArray", "input status: OK, WARN (slow), STALE (stopped), "
                                                               "ERROR (pack does not match battery.*)"),
)


TYPED_OUTPUTS = ParamSpec(
    "typed_outputs", "auto", "string", read_only=True, choices=("auto", "on", "off"),
    doc="also publish uav_prognosis_msgs types (~/prediction_msg, prognosis_event_msg, ~/health_msg): "
        "auto = when the package is importable")


# --------------------------------------------------------------------------- prognosis
def prognosis_specs() -> list[ParamSpec]:
    return [
        *section_specs("battery"),
        # the WLS weights 1/Var(SoC) need a variance battery_estimate does not carry: uniform only
        *section_specs("prognosis", exclude=("weighting",)),
        ParamSpec("prognosis.additional_orders", [1], "integer_array", "1", 1, 4,
                  doc="further polynomial orders fitted and published on ~/prediction only"),
        ParamSpec("model.enabled", False, "bool",
                  doc="also run the model-based predictor (battery model under the recent average power, "
                      "core/model_predictor.py) and publish it on ~/prediction (method model)"),
        ParamSpec("model.soc_std", 0.02, "double", "1", 0.0, 0.5, lo_open=True,
                  doc="SoC standard deviation the model's bounds assume (battery_estimate has no variance)"),
        ParamSpec("model.capacity_std_rel", 0.03, "double", "1", 0.0, 0.5,
                  doc="relative standard deviation of battery_estimate.capacity for the model's bounds"),
        ParamSpec("time_jump_reset_s", 1.0, "double", "s", 0.0, 86400.0, lo_open=True,
                  doc="a stamp this much older than the last one restarts the prognosis"),
        ParamSpec("clock_switch_s", 60.0, "double", "s", 1.0, 1.0e10,
                  doc="a stamp more than this later than the last one is a clock-source switch or a gap: the "
                      "prognosis time line continues across it, the gap is not counted"),
        ParamSpec("stamp_confirm_samples", 3, "integer", "samples", 1, 1000,
                  doc="estimates that must follow a jump back (or unset stamps in a row) before it is believed"),
        ParamSpec("soc_jump_reset", 0.1, "double", "1", 0.0, 1.0, lo_open=True,
                  doc="an SoC change this large from the last used estimate is held as suspect (skipped) unless it "
                      "lasts prognosis.event_hold_s and prognosis.event_min_samples; a lasting rise (a new pack) "
                      "restarts the prognosis"),
        ParamSpec("rmt_warn_s", 120.0, "double", "s", 0.0, 86400.0,
                  doc="diagnostics level WARN when the RMT falls below this"),
        ParamSpec("diagnostics_period_s", 1.0, "double", "s", 0.0, 3600.0,
                  doc="wall-clock period of /diagnostics besides each update; 0 = only at updates"),
        ParamSpec("hardware_id", "", "string", doc="diagnostics hardware_id; '' = the node's namespace"),
        ParamSpec("rmt_period_s", 1.0, "double", "s", 0.0, 3600.0,
                  doc="between predictions, remaining_mission_time counts the last FE down this often "
                      "(seconds of the estimates' time line); 0 = only at predictions"),
        ParamSpec("diagnostics.stale_s", 5.0, "double", "s", 0.0, 3600.0, lo_open=True,
                  doc="/diagnostics STALE when no battery_estimate arrived for this long (wall clock)"),
        TYPED_OUTPUTS,
        ParamSpec("input_qos", "reliable", "string", read_only=True,
                  choices=("reliable", "best_effort", "transient_local"),
                  doc="battery_estimate subscription: reliable; best_effort (any publisher, may lose under "
                      "load); transient_local (also gets battery_estimator's recent history on connecting)"),
        ParamSpec("input_queue_depth", 1000, "integer", "messages", 1, 100000, read_only=True,
                  doc="depth of the battery_estimate subscription"),
    ]


PROGNOSIS_TOPICS = (
    ("sub", "battery_estimate", "sensor_msgs/BatteryState",
     "percentage = SoC, header stamp = sample time (QoS: input_qos)"),
    ("pub", "flight_endurance", "std_msgs/Float64", "FE [s since the first estimate], each accepted update"),
    ("pub", "remaining_mission_time", "std_msgs/Float64", "RMT = FE - now [s], each accepted update and counted "
                                                          "down every rmt_period_s between them"),
    ("pub", "~/prediction_msg", "uav_prognosis_msgs/Prediction", "typed: every prediction (typed_outputs)"),
    ("pub", "~/primary_prediction", "uav_prognosis_msgs/Prediction",
     "typed: the default predictor's predictions only (prognosis.default_predictor), to plot without a filter"),
    ("pub", "prognosis_event_msg", "uav_prognosis_msgs/PrognosisEvent", "typed events, TRANSIENT_LOCAL, last 10"),
    ("pub", "prognosis_event", "std_msgs/String", "JSON {t_s, name, detail, ...}; TRANSIENT_LOCAL, last 10"),
    ("pub", "~/prediction", "std_msgs/String", "JSON {t_s, method, order, fe_s, rmt_s, r2, accepted, "
                                               "fe_lo_s, fe_hi_s, ...}"),
    ("pub", "~/flight_endurance_bounds", "std_msgs/Float64MultiArray",
     "[fe_lo_s, fe_s, fe_hi_s]: the 5 %, central and 95 % FE [s] of each accepted update"),
    ("pub", "/diagnostics", "diagnostic_msgs/DiagnosticArray", "OK/WARN/ERROR with FE and its 5-95 % bounds, RMT, "
                                                               "SoC, R^2, estimated capacity and SoH"),
)


NODES = {
    "sim_propulsion": NodeInfo(
        "sim_propulsion", "the paper's hexarotor mission simulator publishing BatteryState",
        sim_propulsion_specs, SIM_TOPICS,
        "The mission (core: uav_prognosis.core.mission.simulate_mission) is computed at start-up\n"
        "from the battery/vehicle/mission/noise/truth parameters and the seed, then published\n"
        "sample by sample: the same seed gives the same samples as `uav-prognosis simulate`."),
    "battery_estimator": NodeInfo(
        "battery_estimator", "SoC estimation (EKF or Coulomb counting) from BatteryState",
        battery_estimator_specs, ESTIMATOR_TOPICS,
        "battery.* is the model the estimator believes (not the simulated truth).\n"
        "Any parameter may change at run time: the estimator is rebuilt carrying its state\n"
        "(estimator.initial_soc then applies at the next restart: a jump back in time)."),
    "prognosis": NodeInfo(
        "prognosis", "WLS flight-endurance prognosis and threshold events from battery_estimate",
        prognosis_specs, PROGNOSIS_TOPICS,
        "battery.* maps the SVT and end of discharge (volts per cell) to SoC through the OCV.\n"
        "prognosis.polynomial_order is published on flight_endurance / remaining_mission_time;\n"
        "prognosis.additional_orders only on ~/prediction. Changes at run time keep the fit\n"
        "when its inputs (order, initial delay) are unchanged, otherwise it restarts."),
}


def all_parameter_names() -> set[str]:
    """Every parameter name of every node of the package (a shared ``/**`` file may hold any)."""
    return {s.name for n in NODES.values() for s in n.specs()}
