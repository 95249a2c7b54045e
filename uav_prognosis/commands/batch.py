"""``uav-prognosis batch INPUT... --out DIR``: replay a fleet's logs on a Dask cluster.

INPUT: log files, directories (searched recursively for every format ``replay`` reads;
a rosbag2 directory is one log) or globs (quote them: ``'logs/**/*.ulg'``).  Each log
is replayed with the same defaults and options as ``replay``.  A local cluster of
``--workers`` processes on 127.0.0.1 (no dashboard) unless ``--scheduler ADDRESS``
names a running one (its workers must see the logs and DIR under the same paths).

A log that fails is recorded with its one-line error in ``DIR/failed.json`` and the
batch goes on; the exit status is 0 unless nothing could be replayed.  Rerunning with
the same DIR skips the logs already done (same content hash and same options) unless
``--force``.
"""
from __future__ import annotations

import argparse
import sys

from .. import argtypes
from .replay import add_pack_args, add_read_args


def register(sub) -> None:
    p = sub.add_parser("batch", help="replay many flight logs on a Dask cluster into one output folder",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="log file, directory or glob")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (per-flight results, tables)")
    add_read_args(p)
    add_pack_args(p)
    p.add_argument("--initial-soc", type=argtypes.field("estimator.initial_soc"), metavar="X",
                   help="SoC at the first sample of every log "
                   "(default: first resting voltage through the OCV)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--svt-v-per-cell", type=argtypes.field("prognosis.svt_v_per_cell"), metavar="V",
                   help="safety voltage threshold per cell (OCV)")
    g.add_argument("--threshold-soc", type=argtypes.number("--threshold-soc", 0, 1, lo_open=True, hi_open=True),
                   metavar="X", help="predict the time to this SoC instead of the SVT")
    p.add_argument("--model", action="store_true", help="kept for old command lines (as replay --model: the model-based predictor always runs)")
    p.add_argument("--power-profile", metavar="FILE", help="mission power profile (as replay --power-profile)")
    c = p.add_mutually_exclusive_group()
    c.add_argument("--workers", type=argtypes.number("--workers", 1, 1024, integer=True), metavar="N",
                   help="local cluster worker processes (default: CPU count)")
    c.add_argument("--scheduler", metavar="ADDRESS", help="use a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--packs", metavar="FILE", help="pack mapping for logs that do not name their pack: YAML "
                   "PATTERN: PACK or PATTERN: {pack: P, aircraft: A} (glob on the path or name, or a SHA-256 prefix)")
    p.add_argument("--no-logbook", action="store_true",
                   help="every flight starts from the pack as configured (default: a pack's health state is carried "
                        "from one flight to the next in time order; needs estimator.kind ekf_health)")
    p.add_argument("--force", action="store_true", help="redo logs already done in DIR")
    p.add_argument("--no-reports", action="store_true",
                   help="no HTML pages (DIR/flights/*/report.html, DIR/fleet.html)")
    p.add_argument("--no-mcap", action="store_true",
                   help="no results bag per flight (DIR/flights/*/results/, an MCAP for Foxglove; as replay --no-mcap)")
    p.add_argument("--figures", action="store_true",
                   help="also replay's PNG figures per flight (about 1 s each; the HTML page shows the same plots)")
    p.add_argument("--standalone-reports", action="store_true",
                   help="plotly.js inside every flight page (about 4.8 MB each; default: one DIR/plotly.min.js)")
    p.add_argument("--json", action="store_true",
                   help='print {"flights", "failed": [{"path", "error"}], "skipped", "wall_s"} as JSON')
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    p.set_defaults(func=run)


def run(a) -> int:
    from ..batch import replay_options, run_batch
    from ..cli import UserError
    if a.workers is not None and a.workers < 1:
        raise UserError(f"--workers {a.workers}: need at least 1")
    if getattr(a, "config", None):
        from ..core.params import load_config
        load_config(a.config)  # a bad file: one error line and exit 2 here, not a failure per log
    import importlib.util
    missing = [m for m in ("distributed", "pyarrow") + (() if a.no_reports else ("plotly",))
               if importlib.util.find_spec(m) is None]
    if missing:
        raise UserError(f"batch needs {', '.join(missing)} (the fleet extra: pip install 'uav_prognosis[fleet]')"
                        + ("; --no-reports does without plotly" if missing == ["plotly"] else ""))
    opts = replay_options(a) | {"reports": not a.no_reports, "standalone_reports": a.standalone_reports,
                                "mcap": not a.no_mcap, "figures": a.figures}
    res = run_batch(a.inputs, a.out, opts, workers=a.workers, scheduler=a.scheduler,
                    force=a.force, packs=a.packs, logbook=not a.no_logbook, progress=not a.no_progress and not a.json and sys.stderr.isatty())
    s = res.summary()
    if a.json:
        import json
        sys.stdout.write(json.dumps(s, indent=2) + "\n")
    else:
        print(f"{s['flights']} flights replayed, {len(s['failed'])} failed, {s['skipped']} skipped "
              f"(already done) in {s['wall_s']:.1f} s; results in {a.out}")
        for f in s["failed"]:
            print(f"failed: {f['error'] if f['error'].startswith(f['path']) else f['path'] + ': ' + f['error']}")
    return 0 if (s["flights"] or s["skipped"] or not s["failed"]) else 1
