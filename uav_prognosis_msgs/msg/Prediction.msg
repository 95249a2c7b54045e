# One flight-endurance prediction of the prognosis node (~/prediction_msg), accepted or not.
# Times are seconds since the first estimate the node received (t0 in the header's clock:
# header.stamp - t_s). Unknown numbers (a prediction that was not accepted) are NaN.
std_msgs/Header header        # stamp = the estimate the prediction was made at
float64 t_s                   # [s] time of the prediction
string predictor              # label: wls1, wls2, model, model_profile, px4, ...
string method                 # wls (the paper's polynomial), model (battery model), px4 (baseline)
uint8 order                   # polynomial order (0 for non-polynomial predictors)
bool primary                  # the one published on flight_endurance / remaining_mission_time
bool accepted                 # passed the R^2 gate and crossed the threshold within the horizon
bool actionable               # made after the decision threshold (estimated SoC <= 0.6)
string reason                 # why not accepted (r2_gate, no_crossing, ...), '' if accepted
float64 fe_s                  # [s] flight endurance: when the SoC reaches the SVT
float64 fe_lo_s               # [s] 5 % bound
float64 fe_hi_s               # [s] 95 % bound
float64 rmt_s                 # [s] remaining mission time = fe_s - t_s
float64 rmt_lo_s              # [s]
float64 rmt_hi_s              # [s]
float64 soc                   # [1] estimated SoC at t_s
float64 r2                    # [1] fit quality (NaN for non-polynomial predictors)
builtin_interfaces/Time fe_stamp  # the FE as an absolute time in the header's clock (0 if unknown)
