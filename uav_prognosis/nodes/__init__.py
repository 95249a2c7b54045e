"""The ROS 2 nodes: thin adapters over ``uav_prognosis.core``.

``sim_propulsion``, ``battery_estimator`` and ``prognosis`` (one module each, with
``main()`` = the ``ros2 run uav_prognosis <name>`` executable).  Message <-> core
conversions live in ``uav_prognosis.ros_conversions``.  Nothing in the core imports
this package; import it only where rclpy is wanted.
"""
