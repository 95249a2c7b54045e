"""The uav_prognosis nodes for one vehicle, with a preset per autopilot.

    ros2 launch uav_prognosis uav_prognosis.launch.py                                  # simulator, BatteryState
    ros2 launch uav_prognosis uav_prognosis.launch.py autopilot:=px4 sim:=false        # PX4 uXRCE-DDS
    ros2 launch uav_prognosis uav_prognosis.launch.py autopilot:=mavros sim:=false     # /mavros/battery
    ros2 launch uav_prognosis uav_prognosis.launch.py autopilot:=ardupilot sim:=false  # AP_DDS /ap/battery
    ros2 launch uav_prognosis uav_prognosis.launch.py namespace:=uav1 autopilot:=px4   # simulated PX4 under /uav1

| autopilot | battery_estimator reads | simulator (sim:=true) publishes like it |
|---|---|---|
| sim | battery_state (sensor_msgs/BatteryState) | battery_state |
| px4 | fmu/out/battery_status and fmu/out/battery_status_v1 (px4_msgs/BatteryStatus, input.type) | fmu/out/battery_status |
| mavros | mavros/battery (BatteryState, remapped) | mavros/battery |
| ardupilot | ap/battery (BatteryState, remapped) | ap/battery |

Topic names are relative: with namespace:=uav1 they are /uav1/...; without one, /mavros/battery
etc. as the autopilots publish them.  Every subscription is best effort (it matches best-effort
and reliable publishers).  Parameters: the package's config/<node>.yaml (keyed /**) and, if given,
``params_file:=FILE`` (a /** file for all three nodes) and ``sim_params_file:=FILE`` (simulator only).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PRESETS = {  # autopilot: (battery_estimator input.type, its battery_state remap, simulator output_style)
    "sim": ("battery_state", "battery_state", "battery_state"),
    "px4": ("px4_battery_status", "battery_state", "px4"),
    "mavros": ("battery_state", "mavros/battery", "mavros"),
    "ardupilot": ("battery_state", "ap/battery", "ardupilot"),
}


def _config(name):
    return os.path.join(get_package_share_directory("uav_prognosis"), "config", name + ".yaml")


def _flag(context, name):
    return LaunchConfiguration(name).perform(context).lower() in ("1", "true", "yes")


def _nodes(context):
    ns = LaunchConfiguration("namespace").perform(context)
    autopilot = LaunchConfiguration("autopilot").perform(context)
    if autopilot not in PRESETS:
        raise RuntimeError(f"autopilot:={autopilot!r}: one of {', '.join(PRESETS)}")
    input_type, topic, style = PRESETS[autopilot]
    sim_arg = LaunchConfiguration("sim").perform(context).lower()
    sim = autopilot == "sim" if sim_arg in ("", "auto") else sim_arg in ("1", "true", "yes")
    sim_time = _flag(context, "use_sim_time")
    rtf = float(LaunchConfiguration("real_time_factor").perform(context))
    extra = LaunchConfiguration("params_file").perform(context)
    extra = [extra] if extra else []
    common = {"use_sim_time": sim_time}
    nodes = [
        Node(package="uav_prognosis", executable="battery_estimator", name="battery_estimator", namespace=ns,
             parameters=[_config("battery_estimator"), *extra, common, {"input.type": input_type}],
             remappings=[("battery_state", topic)], output="screen"),
        Node(package="uav_prognosis", executable="prognosis", name="prognosis", namespace=ns,
             parameters=[_config("prognosis"), *extra, common], output="screen"),
    ]
    if sim:
        sim_extra = LaunchConfiguration("sim_params_file").perform(context)
        nodes.append(Node(package="uav_prognosis", executable="sim_propulsion", name="sim_propulsion",
                          namespace=ns, output="screen",
                          parameters=[_config("sim_propulsion"), *([sim_extra] if sim_extra else []),
                                      {"real_time_factor": rtf, "publish_clock": sim_time, "output_style": style}]))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("autopilot", default_value="sim", choices=list(PRESETS),
                              description="input preset: sim | px4 | mavros | ardupilot"),
        DeclareLaunchArgument("namespace", default_value="", description="vehicle namespace"),
        DeclareLaunchArgument("sim", default_value="auto",
                              description="start sim_propulsion publishing like the autopilot (auto: only for sim)"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="nodes follow /clock (sim_propulsion then publishes it)"),
        DeclareLaunchArgument("real_time_factor", default_value="1.0",
                              description="simulator speed; 0 = as fast as the graph keeps up"),
        DeclareLaunchArgument("params_file", default_value="", description="extra /** parameters file, all nodes"),
        DeclareLaunchArgument("sim_params_file", default_value="", description="extra parameters file, simulator"),
        OpaqueFunction(function=_nodes),
    ])
