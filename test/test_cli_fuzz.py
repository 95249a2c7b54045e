"""Fuzz test of every CLI command's arguments and files (issue 12, item 8): one ``error:`` line
and exit 2, or a correct result -- never a traceback or a hang.  The cases and the checks are in
``cli_fuzz.py``; ``bench/bench_fuzz.py`` runs >= 10,000 of them and prints the counts."""
from __future__ import annotations

import os

import cli_fuzz as fz
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

EXAMPLES = int(os.environ.get("UAVP_FUZZ_EXAMPLES", "250"))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    fz.environment()
    root = tmp_path_factory.mktemp("fuzz")
    cwd = os.getcwd()
    os.chdir(root)  # commands with a default output folder (demo: out/demo) write here
    try:
        yield fz.make_files(root)
    finally:
        os.chdir(cwd)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_every_command_refuses_bad_input_with_one_error_line(files, data):
    argv = data.draw(fz.argv_cases(files), label="argv")
    assume(fz.cheap(argv))
    o = fz.run_case(argv)
    bad = fz.problems(o)
    assert not bad, f"uav-prognosis {' '.join(argv)}\nexit {o.rc}\nstderr: {o.err[-2000:]}\n" + "\n".join(bad)


def test_the_checklist_of_issue_12(files):
    """The validation tracebacks listed in the issue: each is now one error line and exit 2."""
    cfg = files.root / "rate.yaml"
    cfg.write_text("mission:\n  sample_rate_hz: 0.0001\n")
    cases = [
        ["simulate", "--config", str(cfg)],
        ["record-sim", "--config", str(cfg), files.new_path()],
        ["evaluate", "--config", str(cfg), "--seeds", "1"],
        ["demo", "--config", str(cfg)],
        ["aging", "--v-cut", "0"],
        ["record-sim", "--start-stamp-s", "3e9", files.new_path()],
        ["stack", "--real-time-factor", "nan"],
        ["stack", "--namespace", "bad ns!"],
        ["fit", files.flight_csv, "--capacity-ah", "nan"],
    ]
    for argv in cases:
        o = fz.run_case(argv)
        assert o.rc == 2 and not fz.problems(o), (argv, o.err, o.exc)
