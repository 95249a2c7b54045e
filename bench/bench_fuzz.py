#!/usr/bin/env python3
"""Fuzz every ``uav-prognosis`` command with >= 10,000 generated argument vectors and files.

    python bench/bench_fuzz.py [--cases 10000] [--seed 0] [--commands simulate,replay]

Each case runs ``cli.main`` in this process (the cases and checks: ``test/cli_fuzz.py``) and
must give one ``error:`` line with exit 2, or a correct result -- never a traceback or a hang.
Prints the cases per command and outcome, the CPU time, and every distinct problem with one
argument vector that shows it; exit status 1 if there was any.
"""
from __future__ import annotations

import argparse
import collections
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "test")]

import cli_fuzz as fz  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--cases", type=int, default=10000, help="cases to run (default 10000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--commands", help="comma-separated commands (default: all)")
    a = ap.parse_args(argv)
    fz.environment()
    counts: collections.Counter = collections.Counter()
    skipped = collections.Counter()
    found: dict[str, list[str]] = {}
    cmds = a.commands.split(",") if a.commands else None
    with tempfile.TemporaryDirectory(prefix="uavp-fuzz-") as tmp:
        import os
        os.chdir(tmp)
        files = fz.make_files(pathlib.Path(tmp))
        t_cpu, t_wall = time.process_time(), time.perf_counter()

        @settings(max_examples=a.cases, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        @given(data=st.data())
        def case(data):
            # every example is a case run: an expensive command drawn with only valid arguments
            # (stack/demo/batch/fleet-stack would start a graph or a cluster) is drawn again
            argv = data.draw(fz.argv_cases(files, cmds))
            while not fz.cheap(argv):
                skipped[argv[0]] += 1
                argv = data.draw(fz.argv_cases(files, cmds))
            o = fz.run_case(argv)
            bad = fz.problems(o)
            counts[(argv[0], "problem" if bad else o.kind)] += 1
            for b in bad:
                key = b.strip().splitlines()[-1][:200]
                found.setdefault(key, argv)

        from hypothesis import seed
        seed(a.seed)(case)()
        cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
    total = sum(counts.values())
    print(f"{total} cases run ({sum(skipped.values())} more drawn as valid runs too long to fuzz -- stack/demo/batch/"
          f"fleet-stack, evaluate/record-sim with the default mission -- were drawn again, not run); CPU {cpu:.0f} s, "
          f"wall {wall:.0f} s (machine shared, loaded)")
    cmds_seen = sorted({c for c, _ in counts})
    kinds = sorted({k for _, k in counts})
    print(f"{'command':12} " + " ".join(f"{k:>10}" for k in kinds))
    for c in cmds_seen:
        print(f"{c:12} " + " ".join(f"{counts[(c, k)]:>10}" for k in kinds))
    print(f"{'total':12} " + " ".join(f"{sum(n for (c, kk), n in counts.items() if kk == k):>10}" for k in kinds))
    if found:
        print(f"\n{len(found)} distinct problems:")
        for key, argv in found.items():
            print(f"- {key}\n    uav-prognosis {' '.join(argv)}")
    else:
        print("\nno traceback, no hang, every refusal one error: line with exit 2")
    return 1 if found or total < a.cases else 0


if __name__ == "__main__":
    raise SystemExit(main())
