# A threshold event of the prognosis node (prognosis_event_msg; TRANSIENT_LOCAL, last 10).
string DECISION_THRESHOLD_CROSSED=decision_threshold_crossed
string SVT_REACHED=svt_reached
string END_OF_DISCHARGE_REACHED=end_of_discharge_reached
string R2_GATE_FAILED=r2_gate_failed
std_msgs/Header header        # stamp = the estimate at which it fired
float64 t_s                   # [s] since the first estimate
string name                   # one of the constants above
string detail                 # human-readable detail
