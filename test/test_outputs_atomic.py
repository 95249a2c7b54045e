"""All-or-nothing outputs (issue 12 item 6): one move into place, signals clean up, reused --out, precision."""
from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from uav_prognosis.atomic import MARKER, OutputError, staged_dir, staged_path
from uav_prognosis.report import SUMMARY_KEYS, RunReport, write_report, write_timeseries

CLI = [sys.executable, "-m", "uav_prognosis.cli"]
SHORT = ["--config"]


def _short_yaml(tmp_path):
    import yaml
    f = tmp_path / "short.yaml"
    f.write_text(yaml.safe_dump({"battery": {"capacity_ah": 1.5}, "mission": {"sample_rate_hz": 10.0, "segment_s": 10.0},
                                 "prognosis": {"initial_delay_s": 5.0, "update_period_s": 10.0}}))
    return f


def _report(tag: str, n: int = 5) -> RunReport:
    s = {k: [] for k in SUMMARY_KEYS} | {"tag": tag}
    return RunReport(s, {"t_s": np.arange(n, dtype=float), "x": np.ones(n)}, None,
                     [lambda d, tag=tag: (d / f"only_{tag}.txt").write_text(tag)])


def test_reused_out_holds_only_the_new_run(tmp_path):
    out = tmp_path / "out"
    write_report(out, _report("first"))
    assert (out / "only_first.txt").exists() and (out / MARKER).exists()
    write_report(out, _report("second"))
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([MARKER, "only_second.txt", "summary.json", "timeseries.csv"])
    assert json.loads((out / "summary.json").read_text())["tag"] == "second"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_failure_keeps_the_previous_report_whole(tmp_path):
    out = tmp_path / "out"
    write_report(out, _report("first"))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    bad = _report("second")
    bad.extras.append(lambda d: (_ for _ in ()).throw(RuntimeError("disk full")))
    with pytest.raises(RuntimeError):
        write_report(out, bad)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_foreign_folder_is_never_replaced(tmp_path):
    (tmp_path / "mine.txt").write_text("keep")
    with pytest.raises(OutputError, match="not a uav-prognosis report"):
        with staged_dir(tmp_path):
            pass
    assert (tmp_path / "mine.txt").read_text() == "keep"


def test_stale_staging_of_a_dead_process_is_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".out.staging-{dead}-abc"
    stale.mkdir()
    write_report(tmp_path / "out", _report("x"))
    assert not stale.exists()


def test_times_after_10000_s_keep_full_precision(tmp_path):
    t = 10_000.0 + 0.01 * np.arange(2000)
    write_timeseries(tmp_path / "ts.csv", {"t_s": t, "v": np.full(t.size, 15.123456789)})
    with open(tmp_path / "ts.csv") as f:
        rows = list(csv.DictReader(f))
    back = np.array([float(r["t_s"]) for r in rows])
    assert np.array_equal(back, t) and len(set(back)) == t.size


def _edge_values(rng) -> np.ndarray:
    """Values of every kind: sensor-like, float32-derived, every decimal exponent, powers of ten and
    their neighbours, rounding ties of the 10th digit, zeros, non-finite."""
    pw = 10.0 ** np.arange(-8, 19)
    return np.concatenate([rng.uniform(-100, 100, 200_000), rng.uniform(0, 1, 200_000),
                           10.0 ** rng.uniform(-7, 13, 200_000) * rng.choice([-1, 1], 200_000),
                           np.round(rng.uniform(0, 30, 50_000), 2), np.round(rng.uniform(10, 17, 50_000), 4),
                           np.float32(rng.uniform(0, 1, 50_000)).astype(float), rng.integers(-50, 50, 1000) * 1.0,
                           pw, np.nextafter(pw, 0), np.nextafter(pw, np.inf), -pw,
                           [0.0, -0.0, np.nan, np.inf, -np.inf, 9.9999999995e-5, 9999999999.5, 1234567890.5,
                            1234567891.5, 999.99999995, 0.00012345678905, 2.5, 0.0050000000000000001, 16.691]])


def test_timeseries_text_is_printf_text(tmp_path):
    """write_timeseries formats its columns with array arithmetic (report.format_g): the text is
    exactly C's / Python's "%.10g" and "%.17g" (the times), i.e. what numpy.savetxt wrote, on ~750,000
    values of every kind, ties and edges included, and on times of a long 200 Hz log."""
    from uav_prognosis.report import format_g
    x = _edge_values(np.random.default_rng(7))
    for p, y in ((10, x), (17, np.concatenate([x, 0.005 * np.arange(100_000) + 12_345.0]))):
        got = [bytes(r).replace(b"\0", b"").decode() for r in format_g(y, p)]
        assert got == [f"%.{p}g" % v for v in y.tolist()], p
    n = 40_000  # (several write blocks)
    rng = np.random.default_rng(8)
    cols = {"t_s": np.cumsum(rng.uniform(0.001, 0.02, n)) + 9_990.0, "v": x[:n], "soc": np.float32(x[-n:]),
            "fe_s": x[n:2 * n]}
    write_timeseries(tmp_path / "ts.csv", cols)
    np.savetxt(tmp_path / "ref.csv", np.column_stack([np.asarray(c, dtype=float) for c in cols.values()]),
               fmt=["%.17g", "%.10g", "%.10g", "%.17g"], delimiter=",", header="t_s,v,soc,fe_s", comments="")
    assert (tmp_path / "ts.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()


def test_staged_path_renames_on_success_only(tmp_path):
    p = tmp_path / "bag"
    with pytest.raises(KeyError):
        with staged_path(p) as tmp:
            tmp.mkdir()
            raise KeyError("stop")
    assert not p.exists() and not list(tmp_path.iterdir())
    with staged_path(p) as tmp:
        tmp.mkdir()
        (tmp / "a").write_text("1")
    assert (p / "a").read_text() == "1" and [x.name for x in tmp_path.iterdir()] == ["bag"]


def _wait_for(cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_during_a_report_leaves_nothing(tmp_path, sig):
    """simulate --out stopped by SIGTERM / SIGINT while the report is being staged: no staging folder
    stays, the previous report is untouched."""
    cfg = _short_yaml(tmp_path)
    out = tmp_path / "out"
    r = subprocess.run([*CLI, "simulate", "--config", str(cfg), "--out", str(out), "--no-figures"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = subprocess.Popen([*CLI, "simulate", "--config", str(cfg), "--out", str(out), "--seed", "3"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    staged = lambda: [p for p in tmp_path.iterdir() if p.name.startswith(".out.staging-")]  # noqa: E731
    assert _wait_for(lambda: staged() or proc.poll() is not None, 120), "no staging seen"
    if proc.poll() is not None:
        pytest.skip("the report was written before the signal could be sent")
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], list(tmp_path.iterdir())
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    if proc.returncode == 0 or after != before:
        # the signal came after the one move into place: then the new report is whole
        assert {"summary.json", "timeseries.csv", MARKER} <= set(after) and any(k.startswith("fig") for k in after)
        assert json.loads(after["summary.json"])["parameters"]["seed"] == 3
    else:
        assert after == before  # stopped before the move: the previous report, untouched


def test_convert_stopped_by_sigterm_leaves_no_bag(tmp_path):
    from uav_prognosis.logs.synthetic import synthetic_flight
    log = synthetic_flight(3000, 200, soc0=0.97, seed=1)
    src = tmp_path / "log.csv"
    with open(src, "w") as f:
        f.write("time_s,voltage_v,current_a\n")
        for a, b, c in zip(log.t_s, log.voltage_v, log.current_a):
            f.write(f"{a:.3f},{b:.4f},{c:.3f}\n")
    bag = tmp_path / "bag"
    proc = subprocess.Popen([*CLI, "convert", str(src), str(bag), "--capacity-ah", "10", "--cells", "4"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    partial = lambda: [p for p in tmp_path.iterdir() if p.name.startswith(".bag.partial-")]  # noqa: E731
    assert _wait_for(lambda: partial() or proc.poll() is not None, 120)
    if proc.poll() is not None:
        pytest.skip("the bag was written before the signal could be sent")
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert not partial()
    if proc.returncode == 0 or bag.exists():  # the signal came after the one rename: the bag is whole
        assert (bag / "metadata.yaml").exists()
        pytest.skip("the bag was in place before the signal arrived")
    r = subprocess.run([*CLI, "convert", str(src), str(bag), "--capacity-ah", "10", "--cells", "4"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr  # the name is free: a new bag is written
    assert (bag / "metadata.yaml").exists()


class _SignalInFinalizer:
    """A signal whose handler runs inside a finalizer (a weakref callback, ``__del__``: matplotlib and
    the GC run them all the time): Python prints "Exception ignored in ..." and carries on."""

    def __init__(self, sig):
        self.sig = sig

    def __del__(self):
        signal.raise_signal(self.sig)
        sum(range(1000))  # (the handler runs here, its exception swallowed)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # (the swallowed one)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.parametrize("kind", ["dir", "path"])
def test_a_signal_swallowed_by_a_finalizer_still_stops_the_output(tmp_path, sig, kind, request):
    """Ctrl-C (or SIGTERM) handled inside a finalizer must not let the run commit its output and
    exit 0 (seen: `replay --out` got SIGINT while writing its figures, printed "Exception ignored
    ... KeyboardInterrupt", wrote the report and exited 0): the staging place is removed and
    the signal's exception comes out of the ``with``."""
    target = tmp_path / ("out" if kind == "dir" else "x.bag")
    expected = KeyboardInterrupt if sig == signal.SIGINT else SystemExit
    if sig == signal.SIGINT and signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        # a fresh `replay` process has Python's own SIGINT handler; in the suite an earlier test may
        # have left another (rclpy's, after a node test) or an ignored one (a background CI shell)
        prev = signal.signal(signal.SIGINT, signal.default_int_handler)
        request.addfinalizer(lambda: signal.signal(signal.SIGINT, prev))
    with pytest.raises(expected) as e:
        with (staged_dir(target) if kind == "dir" else staged_path(target)) as stage:
            if kind == "path":
                stage.mkdir()
            (stage / "data.txt").write_text("x")
            _SignalInFinalizer(sig)  # dropped at once: __del__ runs here
    if sig == signal.SIGTERM:
        assert e.value.code == 143
    assert not target.exists()
    assert [p.name for p in tmp_path.iterdir()] == []
