"""Truth models: the built-in simulator (``ecm``, core/mission.py) or a PyBaMM pack (``pybamm``).

Commands that fly a mission (simulate, stack, evaluate) take ``--truth ecm|pybamm``; this module
dispatches, so the core stays free of optional dependencies (pybamm is imported lazily).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..core.mission import MissionResult, Truth, simulate_mission
from ..core.params import Config

TRUTH_MODELS = ("ecm", "pybamm")


@dataclass(frozen=True)
class TruthSpec:
    """Which pack is flown: ``truth`` for the built-in simulator, ``pack`` (a
    :class:`~uav_prognosis.truth.pybamm_truth.PybammPack`) for PyBaMM."""
    model: str = "ecm"
    truth: Truth = dataclasses.field(default_factory=Truth)
    pack: object = None

    def to_dict(self) -> dict:
        d = {"model": self.model, "soh": self.truth.soh, "resistance_scale": self.truth.resistance_scale,
             "initial_soc": self.truth.initial_soc}
        if self.pack is not None:
            d["pybamm"] = self.pack.to_dict()
        return d


def fly(cfg: Config, spec: TruthSpec, seed: int = 0, noise: bool | None = None,
        disturbance_w=None) -> MissionResult:
    """The mission on the chosen pack, measured by the core's sensors."""
    if spec.model == "pybamm":
        from .pybamm_truth import flight
        return flight(cfg, spec.pack, seed=seed, noise=noise, disturbance_w=disturbance_w)
    return simulate_mission(cfg, spec.truth, seed=seed, noise=noise, disturbance_w=disturbance_w)


def estimator_config(cfg: Config, spec: TruthSpec) -> Config:
    """The configuration the estimator runs with: cfg itself for the built-in simulator (its pack
    is the configured one); for PyBaMM, battery.* from a characterisation of the new pack."""
    if spec.model == "pybamm":
        from .pybamm_truth import estimator_config as ec
        return ec(cfg, spec.pack)
    return cfg


def add_truth_args(p) -> None:
    """--truth and the PyBaMM pack's flags (the --true-* flags of the simulator apply to both)."""
    g = p.add_argument_group("truth model")
    g.add_argument("--truth", choices=TRUTH_MODELS, default="ecm",
                   help="the simulated pack: ecm = the built-in equivalent circuit (the estimator's own model), "
                        "pybamm = a PyBaMM electrochemical cell model (extra 'pybamm'); default ecm")
    g.add_argument("--pybamm-set", default="Ai2020", metavar="NAME",
                   help="PyBaMM parameter set: Ai2020 (default), Marquis2019 (Chen2020 characterises but its "
                        "flight does not solve in PyBaMM's power mode here: refused)")
    g.add_argument("--pybamm-model", default="SPMe", choices=("SPMe", "DFN"), help="PyBaMM model (default SPMe)")
    g.add_argument("--ambient-c", type=float, default=25.0, metavar="DEGC",
                   help="pybamm: ambient temperature (default 25)")
    g.add_argument("--pack-initial-c", type=float, default=None, metavar="DEGC",
                   help="pybamm: pack temperature at take-off (default: the ambient)")
    g.add_argument("--pybamm-parallel", type=int, default=None, metavar="N",
                   help="pybamm: cells in parallel (default: battery.capacity_ah / the cell's nominal capacity)")


def spec_from_args(a, truth: Truth) -> TruthSpec:
    if getattr(a, "truth", "ecm") != "pybamm":
        return TruthSpec("ecm", truth)
    from .pybamm_truth import PybammPack
    pack = PybammPack(parameter_set=a.pybamm_set, model=a.pybamm_model, ambient_c=a.ambient_c,
                      initial_c=a.pack_initial_c, initial_soc=truth.initial_soc, capacity_scale=truth.soh,
                      resistance_scale=truth.resistance_scale, parallel=a.pybamm_parallel)
    return TruthSpec("pybamm", truth, pack)
