"""The predictor protocol, its context object and the one registry of predictors.

A predictor (the paper's WLS polynomial, the model-based predictor, the PX4-style baseline,
...) derives from :class:`Predictor`:

* ``label`` identifies it in a set (``wls1``, ``wls2``, ``model``, ``model_profile``, ``px4``);
  every prediction it makes carries it as ``predictor``; ``method`` and ``order`` describe it;
* ``add(t_s, soc, soc_var, v, i)`` -- called for every estimate when ``needs_samples`` is true
  (time since the first sample [s], estimated SoC and its variance, measured V and I);
* ``predict(t_a, ctx) -> Prediction`` -- a prediction at t_a from the :class:`PredictContext`
  (SoC and its variance, the estimator's :class:`~.estimator_base.ModelState`, the load
  tracker, the OCV);
* ``carry_from(old) -> bool`` -- take over what a predictor of the same label accumulated
  (a run-time parameter change); False if it must start afresh.

:func:`build_predictors` builds a selection of labels for a configuration; it is what
simulate, replay, evaluate, the prognosis node and the benchmarks use.  Adding a predictor is
one module with the class and a factory plus one :func:`register_predictor` line below.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

#: standard normal 95 % quantile: the 5-95 % bounds are +-Z90 sigma
Z90 = 1.6448536269514722


@dataclass
class PredictContext:
    """What a predictor may use at prediction time besides its own history."""
    soc: float
    soc_var: float
    model_state: Any = None  # estimator_base.ModelState (None: unknown)
    load: Any = None  # load.LoadTracker of the recent electrical power (None: unknown)
    ocv: Any = None  # battery.OCV of the configured pack


class Predictor:
    label = ""
    method = ""
    order = 0
    #: whether :meth:`add` must see every estimate (False: it predicts from the context alone)
    needs_samples = True

    def add(self, t_s: float, soc: float, soc_var: float = 0.0, v: float = float("nan"),
            i: float = float("nan")) -> None:
        """One estimate (nothing to keep by default)."""

    def add_block(self, t_s, soc, soc_var, v, i) -> None:
        """:meth:`add` for each estimate of a block (arrays, times increasing), in order; a
        predictor may do it vectorised, with the same result (``run_offline``)."""
        add = self.add
        for args in zip(*(np.asarray(a, dtype=float).tolist() for a in (t_s, soc, soc_var, v, i))):
            add(*args)

    def predict(self, t_a: float, ctx: PredictContext):  # pragma: no cover - abstract
        raise NotImplementedError

    def carry_from(self, old: "Predictor") -> bool:
        """Continue from ``old`` (same label, older parameters); True when nothing is lost."""
        return True


# -- registry ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PredictorEntry:
    name: str  # label, or a family prefix ("wls": wls1, wls2, ...)
    target: str  # "module:factory"; factory(cfg, soc_svt, label, **options) -> Predictor
    doc: str = ""
    family: bool = False  # name is a prefix followed by the polynomial order

    def factory(self) -> Callable:
        mod, fn = self.target.split(":")
        return getattr(importlib.import_module(mod), fn)


PREDICTORS: dict[str, PredictorEntry] = {}


def register_predictor(name: str, target: str, doc: str = "", family: bool = False) -> None:
    if name in PREDICTORS:
        raise ValueError(f"predictor {name!r} registered twice")
    PREDICTORS[name] = PredictorEntry(name, target, doc, family)


def _entry(label: str) -> PredictorEntry:
    if label in PREDICTORS and not PREDICTORS[label].family:
        return PREDICTORS[label]
    for e in PREDICTORS.values():
        if e.family and label.startswith(e.name) and label[len(e.name):].isdigit():
            return e
    names = [e.name + "<order>" if e.family else e.name for e in PREDICTORS.values()]
    raise ValueError(f"predictor {label!r}: allowed {', '.join(names)}")


def default_selection(cfg, orders=None, model: bool = False, profile: bool = False) -> list[str]:
    """WLS of each order (default: the configured one), then "model", then "model_profile"."""
    sel = [f"wls{o}" for o in dict.fromkeys(orders or (cfg.prognosis.polynomial_order,))]
    if model:
        sel.append("model")
    if profile:
        sel.append("model_profile")
    return sel


def build_predictors(cfg, selection=None, **options) -> list[Predictor]:
    """The predictors named in ``selection`` (labels; default: the configured WLS order) for ``cfg``.

    ``options`` go to the factories that take them (``power_profile`` for ``model_profile``).
    """
    from .battery import svt_soc
    selection = list(selection) if selection is not None else default_selection(cfg)
    if len(set(selection)) != len(selection):
        raise ValueError(f"predictors {selection}: each label once")
    s_svt = svt_soc(cfg.battery, cfg.prognosis)
    return [_entry(label).factory()(cfg, s_svt, label, **options) for label in selection]


def predictor_names() -> tuple[str, ...]:
    return tuple(e.name + "<order>" if e.family else e.name for e in PREDICTORS.values())


# one line per predictor
register_predictor("wls", "uav_prognosis.core.prognosis:make_wls",
                   "the paper's WLS polynomial of the estimated SoC (eqs. 12-13); wls<order>", family=True)
register_predictor("model", "uav_prognosis.core.model_predictor:make_model",
                   "battery model (eqs. 1-4) under the recent average power")
register_predictor("model_profile", "uav_prognosis.core.model_predictor:make_model_profile",
                   "battery model under the mission power profile (option power_profile)")
register_predictor("px4", "uav_prognosis.core.baselines:make_px4",
                   "PX4-style baseline: voltage/Coulomb-blended SoC, charge left over the filtered current")
