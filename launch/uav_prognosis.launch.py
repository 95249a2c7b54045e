"""The three uav_prognosis nodes for one vehicle, for a real ROS 2 Jazzy install.

    ros2 launch uav_prognosis uav_prognosis.launch.py                      # simulator included
    ros2 launch uav_prognosis uav_prognosis.launch.py namespace:=uav1 sim:=false
                                                       # on a vehicle: battery_state from MAVROS etc.
    ros2 launch uav_prognosis uav_prognosis.launch.py real_time_factor:=20.0 use_sim_time:=true

Parameters come from the package's config/<node>.yaml (every key documented there);
its ros__parameters are passed as dictionaries, so they apply under any namespace.
Remap battery_state to your driver's topic (e.g. MAVROS: mavros/battery) with
battery_state:=... .  launch and launch_ros are not available as PyPI wheels, so this
file is not run by the tests; `uav-prognosis stack` starts the same graph without them.
"""
import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _params(name):
    path = os.path.join(get_package_share_directory("uav_prognosis"), "config", name + ".yaml")
    with open(path) as f:
        return yaml.safe_load(f)[name]["ros__parameters"]


def _nodes(context):
    ns = LaunchConfiguration("namespace").perform(context)
    sim = LaunchConfiguration("sim").perform(context).lower() in ("1", "true", "yes")
    sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() in ("1", "true", "yes")
    rtf = float(LaunchConfiguration("real_time_factor").perform(context))
    battery_state = LaunchConfiguration("battery_state").perform(context)
    common = {"use_sim_time": sim_time}
    nodes = [
        Node(package="uav_prognosis", executable="battery_estimator", name="battery_estimator", namespace=ns,
             parameters=[_params("battery_estimator"), common], remappings=[("battery_state", battery_state)],
             output="screen"),
        Node(package="uav_prognosis", executable="prognosis", name="prognosis", namespace=ns,
             parameters=[_params("prognosis"), common], output="screen"),
    ]
    if sim:
        nodes.append(Node(package="uav_prognosis", executable="sim_propulsion", name="sim_propulsion",
                          namespace=ns, output="screen",
                          parameters=[_params("sim_propulsion"),
                                      {"real_time_factor": rtf, "publish_clock": sim_time}],
                          remappings=[("battery_state", battery_state)]))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="", description="vehicle namespace"),
        DeclareLaunchArgument("sim", default_value="true", description="start sim_propulsion"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="nodes follow /clock (sim_propulsion then publishes it)"),
        DeclareLaunchArgument("real_time_factor", default_value="1.0",
                              description="simulator speed; 0 = as fast as the graph keeps up"),
        DeclareLaunchArgument("battery_state", default_value="battery_state",
                              description="BatteryState input topic (e.g. mavros/battery)"),
        OpaqueFunction(function=_nodes),
    ])
