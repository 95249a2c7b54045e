"""``uav-prognosis demo``: what ``make demo`` runs (the simulated mission through the prognosis)."""
from __future__ import annotations

from . import simulate


def register(sub) -> None:
    p = sub.add_parser("demo", help="the main job on the built-in simulator (what `make demo` runs)")
    p.add_argument("--out", metavar="DIR", default="out/demo", help="report folder (default out/demo)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(a) -> int:
    args = simulate.argparse.Namespace(config=None, seed=a.seed, true_soh=1.0, true_resistance_scale=1.0,
                                       true_initial_soc=1.0, noise=None, out=a.out, json=False,
                                       no_figures=False)
    return simulate.run(args)
