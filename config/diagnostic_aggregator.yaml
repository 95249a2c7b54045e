# diagnostic_aggregator analyzers for uav_prognosis (keyed /** so it applies under any namespace):
#   ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file config/diagnostic_aggregator.yaml
# Groups the battery_estimator input status ("<node>: input": OK / WARN slow / STALE stopped /
# ERROR pack does not match the configuration) and the prognosis status ("uav_prognosis: <ns>/prognosis":
# FE, RMT, events; STALE when battery_estimate stops) under /Battery in /diagnostics_agg.
/**:
  ros__parameters:
    path: Vehicle
    analyzers:
      battery:
        type: diagnostic_aggregator/AnalyzerGroup
        path: Battery
        input:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Input
          contains: [": input"]
          timeout: 5.0
        prognosis:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Prognosis
          startswith: ["uav_prognosis: "]
          timeout: 5.0
