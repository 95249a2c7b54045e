"""The one registry of estimator kinds (``estimator.kind``).

:func:`make_estimator`, the ``estimator.kind`` choices of ``core/params.py``, the CLI choices and
every display label come from :data:`ESTIMATOR_KINDS`.  Adding a kind is one new module with
the class (deriving from :class:`uav_prognosis.core.estimator_base.EstimatorBase`) plus one
``register_estimator`` line at the bottom of this module.

The classes are imported lazily (``"module:Class"``), so this module imports nothing of the
package and no import cycle can run through it (``test/test_imports.py``).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field


# -- the registry ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EstimatorKind:
    name: str  # the estimator.kind value
    target: str  # "package.module:Class" or a factory with the constructor's signature
    label: str  # display label (figures, tables)
    doc: str = ""
    column: str = ""  # timeseries.csv column suffix: soc_<column>
    extra: dict = field(default_factory=dict)

    def load(self):
        mod, cls = self.target.split(":")
        return getattr(importlib.import_module(mod), cls)


ESTIMATOR_KINDS: dict[str, EstimatorKind] = {}


def register_estimator(name: str, target: str, label: str, doc: str = "", column: str | None = None) -> None:
    if name in ESTIMATOR_KINDS:
        raise ValueError(f"estimator kind {name!r} registered twice")
    ESTIMATOR_KINDS[name] = EstimatorKind(name, target, label, doc, column or name)


def estimator_kinds() -> tuple[str, ...]:
    return tuple(ESTIMATOR_KINDS)


def estimator_label(kind: str) -> str:
    return ESTIMATOR_KINDS[kind].label


def estimator_column(kind: str) -> str:
    """The timeseries column of this kind's SoC (``soc_ekf``, ``soc_cc``, ...)."""
    return "soc_" + ESTIMATOR_KINDS[kind].column


def make_estimator(battery, est, kind: str | None = None, initial_soc: float | None = None) :
    kind = kind or est.kind
    entry = ESTIMATOR_KINDS.get(kind)
    if entry is None:
        raise ValueError(f"estimator.kind = {kind!r}: allowed {', '.join(repr(k) for k in ESTIMATOR_KINDS)}")
    return entry.load()(battery, est, initial_soc)


# one line per estimator kind (the order is that of the choices and the documentation)
register_estimator("ekf", "uav_prognosis.core.ekf_adaptive:make_ekf", "EKF",
                   "2-state EKF of eq. 14 / Algorithm 1")
register_estimator("coulomb", "uav_prognosis.core.estimators:CoulombCounter", "Coulomb counting",
                   "Coulomb counting (eq. 1)", column="cc")
register_estimator("ekf_health", "uav_prognosis.core.health:HealthEKF", "EKF with health states",
                   "EKF that also estimates R_int and capacity")
