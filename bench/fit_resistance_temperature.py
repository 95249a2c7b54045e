"""Fit the Arrhenius coefficient of the pack resistance (``battery.r_temp_coeff_k``) on real flights.

    .venv/bin/python bench/fit_resistance_temperature.py

On every flight log with the aircraft's gauge and a battery temperature (the Phantom 3
records and the Phantom 4 Pro export in ../shared/data/flights/), the apparent total
resistance of each loaded sample is (OCV(gauge) - V) / I with the LiHV OCV of the pack
(``chemistry lihv``); samples at more than half the flight's peak current after the
first minute (the RC pair settled) are kept.  ``ln R = a_pack + k / T`` is fitted by
least squares with one intercept per battery (folder and learned capacity: the Phantom 3
chains' pack, the packs of flights 5 and 6, the Phantom 4 Pro pack), so k comes from the temperature changes, within and across flights,
not from the packs' different sizes.  Leave-one-flight-out refits show how stable k is.
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_prognosis.core import chemistry  # noqa: E402
from uav_prognosis.core.battery import OCV  # noqa: E402
from uav_prognosis.core.params import BatteryParams  # noqa: E402
from uav_prognosis.logs import read_log  # noqa: E402

FLIGHTS = ROOT.parent / "shared" / "data" / "flights"


def samples(path: pathlib.Path):
    log = read_log(path)
    if log.gauge_soc is None or log.temperature_c is None:
        return None, None
    ocv = OCV(chemistry.apply(BatteryParams(cells=log.cells), "lihv"))
    i, v, g, tc = log.current_a, log.voltage_v, log.gauge_soc, log.temperature_c
    ok = (log.t_s > 60.0) & (i > 0.5 * np.nanmax(i)) & np.isfinite(g) & np.isfinite(tc)
    r = (ocv.voltage_array(g[ok]) - v[ok]) / i[ok]
    keep = r > 0
    # one pack = one folder and learned capacity (the Phantom 3 flights 5 and 6 are other packs)
    return f"{path.parent.name}@{log.capacity_ah}", (np.log(r[keep]), 1.0 / (tc[ok][keep] + 273.15))


def fit(groups: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> float:
    """k of ln R = a_group + k / T over all samples (one intercept per pack)."""
    rows, ys = [], []
    names = list(groups)
    for j, name in enumerate(names):
        for lr, inv_t in groups[name]:
            x = np.zeros((len(lr), len(names) + 1))
            x[:, j] = 1.0
            x[:, -1] = inv_t
            rows.append(x)
            ys.append(lr)
    coef, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(ys), rcond=None)
    return float(coef[-1])


def main(argv=None) -> int:
    import argparse
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    data = {}
    for p in sorted(FLIGHTS.glob("*/*.csv")):
        pack, s = samples(p)
        if s is not None and len(s[0]) > 5:
            data[p] = (pack, s)
    if not data:
        print(f"no flights with gauge and temperature under {FLIGHTS}")
        return 2
    groups: dict[str, list] = {}
    for pack, s in data.values():
        groups.setdefault(pack, []).append(s)
    k = fit(groups)
    print(f"{sum(len(s[0]) for _, s in data.values())} loaded samples from {len(data)} flights")
    for p, (pack, (lr, inv_t)) in data.items():
        t = 1.0 / inv_t - 273.15
        print(f"  {p.stem if p.stem != 'flight' else pack:<12} {len(lr):4d} samples, {t.min():5.1f}-{t.max():5.1f} degC, "
              f"median R {1000 * np.exp(np.median(lr)):5.1f} mOhm")
    print(f"k = E_a/R = {k:.0f} K (R halves every {np.log(2) / k * 298.15 ** 2:.0f} K near 25 degC)")
    loo = []
    for p, (pack, s) in data.items():
        g = {n: [x for x in v if x is not s] for n, v in groups.items()}
        g = {n: v for n, v in g.items() if v}
        loo.append(fit(g))
    print(f"leave one flight out: k from {min(loo):.0f} to {max(loo):.0f} K")
    return 0


if __name__ == "__main__":
    sys.exit(main())
