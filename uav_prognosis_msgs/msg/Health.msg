# Battery health found in flight by estimator.kind ekf_health (battery_estimator/health_msg, <= 1 Hz).
std_msgs/Header header
float64 capacity_ah           # [Ah] usable capacity C_T
float64 capacity_std_ah       # [Ah] its standard deviation
float64 soh                   # [1] C_T / C_0
float64 r_int_ohm             # [ohm] pack ohmic resistance
float64 r_int_std_ohm         # [ohm]
float64 r_scale               # [1] resistance relative to the configured one
