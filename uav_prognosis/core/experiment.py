"""The paper's experiment (Sec. 5): the mission with both estimators and both polynomial orders."""
from __future__ import annotations

from dataclasses import dataclass

from .metrics import rmse
from .mission import MissionResult, Truth, simulate_mission
from .params import Config
from .pipeline import OfflineRun, run_offline
from .predictor_base import build_predictors, default_selection
from .prognosis import prediction_label

ESTIMATORS = ("ekf", "coulomb")
ORDERS = (1, 2)


@dataclass
class ExperimentResult:
    cfg: Config
    mission: MissionResult
    runs: dict[str, OfflineRun]  # by estimator kind
    seed: int
    noise: bool

    @property
    def primary(self) -> OfflineRun:
        return self.runs[self.cfg.estimator.kind]

    def summary(self) -> dict:
        m = self.mission
        preds = []
        for kind in self.runs:
            preds.extend(p.to_dict() for p in self.runs[kind].predictions)
        preds.sort(key=lambda p: (p["t_s"], p["estimator"] != self.cfg.estimator.kind, p["order"]))
        # the default predictor of the configured estimator is "primary" (as the node's ~/prediction)
        labels = {prediction_label(p) for p in self.primary.predictions}
        default = self.cfg.prognosis.default_predictor
        default = default if default in labels else f"wls{self.cfg.prognosis.polynomial_order}"
        for p in preds:
            p["primary"] = p["estimator"] == self.cfg.estimator.kind and prediction_label(p) == default
        return {
            "default_predictor": default,
            "true_fe_s": m.true_fe_s,
            "true_eod_s": m.true_eod_s,
            "soc_svt": m.soc_svt,
            "soc_eod": m.soc_eod,
            "duration_s": float(m.t_s[-1]) if len(m) else 0.0,
            "samples": len(m),
            "soc_rmse": {k: rmse(r.soc, m.soc_true) for k, r in self.runs.items()},
            "estimator": self.cfg.estimator.kind,
            "predictions": preds,
            "events": [e.to_dict() for e in self.primary.events],
            "events_by_estimator": {k: [e.to_dict() for e in r.events] for k, r in self.runs.items()},
            "saturated_samples": m.saturated_samples,
            "parameters": {**self.cfg.to_dict(),
                           "truth": {"model": m.extra.get("truth_model", "ecm"), "soh": m.truth.soh,
                                     "resistance_scale": m.truth.resistance_scale,
                                     "initial_soc": m.truth.initial_soc,
                                     **({"pybamm": m.extra["pybamm"]} if "pybamm" in m.extra else {})},
                           "seed": self.seed, "noise": self.noise},
        }


def run_experiment(cfg: Config, truth: Truth | None = None, seed: int = 0, noise: bool | None = None,
                   estimators=ESTIMATORS, orders=ORDERS, model: bool = True,
                   power_profile=None, mission: MissionResult | None = None) -> ExperimentResult:
    """The mission through each estimator.  Beside the WLS orders, ``model`` adds the model-based
    predictor under the recent average power (method "model", forecast "average") and a
    ``power_profile`` (core.model_predictor.PowerProfile) one under that plan (forecast "profile")."""
    noise_on = cfg.noise.enabled if noise is None else noise
    # ``mission``: an already flown mission (another truth model, uav_prognosis.truth)
    m = mission if mission is not None else simulate_mission(cfg, truth, seed=seed, noise=noise_on)
    if cfg.estimator.kind not in estimators:
        estimators = tuple(estimators) + (cfg.estimator.kind,)

    selection = default_selection(cfg, orders, model, power_profile is not None)

    def predictors():
        return build_predictors(cfg, selection, power_profile=power_profile)
    # the pack's temperature where the truth has one (PyBaMM's lumped thermal model), as a pack sensor reports it
    temp = m.sensor_temperature_c()
    runs = {k: run_offline(cfg, m.t_s, m.voltage_v, m.current_a, k, orders, predictors=predictors(),
                           temperature_c=temp)
            for k in estimators}
    return ExperimentResult(cfg, m, runs, seed, noise_on)
