"""Logs from streams and big files: one pass, nothing lost, bounded memory, clear refusals."""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import threading

import numpy as np
import pytest

from uav_prognosis.logs import LogError, csvlog, read_log

REPO = pathlib.Path(__file__).resolve().parents[1]


def _write_csv(path: pathlib.Path, n: int = 5000, bad_rows=()) -> None:
    t = np.arange(n) * 0.1
    v = 16.8 - 2.0 * t / t[-1]
    i = 10.0 + np.sin(t)
    with open(path, "w") as f:
        f.write("time_s,voltage_v,current_a\n")
        for k in range(n):
            if k in bad_rows:
                f.write(f"{t[k]:.1f},oops,{i[k]:.4f}\n")
            else:
                f.write(f"{t[k]:.1f},{v[k]:.4f},{i[k]:.4f}\n")


def _cli(args, stdin=None, env=None, timeout=60):
    e = dict(os.environ, PYTHONPATH=str(REPO), **(env or {}))
    return subprocess.run([sys.executable, "-m", "uav_prognosis.cli", *args], input=stdin,
                          capture_output=True, timeout=timeout, env=e)


def test_blocks_give_the_same_log_as_one_read(tmp_path, monkeypatch):
    p = tmp_path / "f.csv"
    _write_csv(p, 5000, bad_rows={17, 4000})
    whole = read_log(p)
    monkeypatch.setattr(csvlog, "CHUNK_BYTES", 64)  # about 1,500 blocks, two of them with a bad row
    blocks = read_log(p)
    assert len(whole) == len(blocks) == 4998
    np.testing.assert_array_equal(whole.t_s, blocks.t_s)
    np.testing.assert_array_equal(whole.voltage_v, blocks.voltage_v)
    np.testing.assert_array_equal(whole.current_a, blocks.current_a)
    assert any("skipped 2 malformed" in w for w in blocks.warnings)


def test_stdin_and_pipes_lose_nothing(tmp_path):
    p = tmp_path / "f.csv"
    _write_csv(p, 3000)
    data = p.read_bytes()
    assert len(data) > 8192 * 4  # more than any detection peek
    args = ["--capacity-ah", "5", "--cells", "4", "--json"]
    ref = _cli(["replay", str(p), *args])
    assert ref.returncode == 0, ref.stderr
    for spec in (["-"], ["/dev/stdin"], ["/dev/stdin", "--format", "csv"]):
        r = _cli(["replay", *spec, *args], stdin=data)
        assert r.returncode == 0, r.stderr
        import json
        a, b = json.loads(ref.stdout), json.loads(r.stdout)
        assert a["samples"] == b["samples"] == 3000
        assert a["predictions"] == b["predictions"]
        assert a["events"] == b["events"]


def test_fifo_with_a_writer_is_read_whole(tmp_path):
    p = tmp_path / "f.csv"
    _write_csv(p, 2000)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)

    def writer():
        with open(fifo, "wb") as f:
            f.write(p.read_bytes())

    th = threading.Thread(target=writer)
    th.start()
    log = read_log(fifo)
    th.join(10)
    assert len(log) == 2000 and log.source == str(fifo)


def test_fifo_without_writer_times_out(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    r = _cli(["replay", str(fifo), "--capacity-ah", "5"], env={"UAV_PROGNOSIS_STREAM_TIMEOUT_S": "1"},
             timeout=30)
    assert r.returncode == 2
    err = r.stderr.decode().strip().splitlines()
    assert len(err) == 1 and "no data arrived for 1 s" in err[0]


def test_devices_and_empty_streams_are_refused():
    r = _cli(["replay", "/dev/zero", "--capacity-ah", "5"], timeout=30)
    assert r.returncode == 2 and b"a device, not a log" in r.stderr
    r = _cli(["replay", "-", "--capacity-ah", "5"], stdin=b"")
    assert r.returncode == 2 and b"the stream is empty" in r.stderr


def test_stream_size_cap(tmp_path):
    r = _cli(["replay", "-", "--capacity-ah", "5"], stdin=b"time_s,voltage_v,current_a\n" + b"1,2,3\n" * 1000,
             env={"UAV_PROGNOSIS_MAX_STREAM_BYTES": "1000"})
    assert r.returncode == 2 and b"longer than" in r.stderr


def test_long_first_line_is_an_error_not_a_traceback(tmp_path):
    p = tmp_path / "long.csv"
    p.write_text("time_s,voltage_v,current_a," + "x" * 200_000 + "\n1,16,10,\n")
    with pytest.raises(LogError, match="first line is longer"):
        read_log(p)
    r = _cli(["replay", str(p), "--capacity-ah", "5"])
    assert r.returncode == 2 and b"Traceback" not in r.stderr


def test_reader_leaves_callers_arrays_alone():
    from uav_prognosis.logs import finalize
    t = np.arange(10.0) + 100.0
    v = np.full(10, 16.0)
    i = np.full(10, 5.0)
    log = finalize(t, v, i, fmt="csv", source="x")
    assert t[0] == 100.0 and log.t_s[0] == 0.0 and log.t0_s == 100.0


def test_log_formats_come_from_one_registry():
    """FORMATS, the CSV dialects, detection and dispatch all come from register_format lines."""
    import uav_prognosis.logs as L
    assert L.FORMATS == tuple(L._FORMATS) and set(L.CSV_FORMATS) <= set(L.FORMATS)
    for f in L._FORMATS.values():
        assert callable(L._resolve(f.reader)), f.name
        if f.sniff:
            assert callable(L._resolve(f.sniff)), f.name
        assert set(f.options) <= {"topic", "instance", "battery", "columns"}


def test_a_registered_format_is_read_through_its_line(tmp_path, monkeypatch):
    import uav_prognosis.logs as L
    p = tmp_path / "f.csv"
    _write_csv(p, 100)
    monkeypatch.setitem(L._FORMATS, "mine", L.LogFormat("mine", ".csvlog:read_plain_csv", ("columns",), csv=True))
    monkeypatch.setattr(L, "FORMATS", L.FORMATS + ("mine",))
    log = L.read_log(p, "mine")
    assert len(log) == 100


def _peak_rss_kb(args) -> int:
    """Peak resident memory [KiB] of one ``uav-prognosis`` run (bench/bench_replay.py's child probe)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_replay", REPO / "bench" / "bench_replay.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rc, peak_mb, _cpu, _wall, err = bench.run_measured(args, REPO)
    assert rc == 0, err
    return int(peak_mb * 1024)


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc for the peak memory")
def test_replay_memory_grows_by_under_45_bytes_per_row(tmp_path):
    """The 10-million-row target (<= 500 MB) in small: ``replay --out`` (estimates, timeseries.csv,
    HTML page) on 600,000 rows against 100,000: the log's three float64 columns (24 bytes a row)
    and the estimates (13) are all that may grow with the log; one more whole-log float64 copy
    anywhere (8 bytes a row) fails this."""
    from uav_prognosis.logs.synthetic import write_long_flight_csv
    rss = {}
    for rows in (100_000, 600_000):
        p = tmp_path / f"long_{rows}.csv"
        write_long_flight_csv(p, rows)
        rss[rows] = _peak_rss_kb(["replay", str(p), "--capacity-ah", "100", "--cells", "4", "--out",
                                  str(tmp_path / f"o{rows}"), "--no-mcap", "--no-figures"])
        assert (tmp_path / f"o{rows}" / "timeseries.csv").stat().st_size > 40 * rows
        p.unlink()
    per_row = (rss[600_000] - rss[100_000]) * 1024 / 500_000
    print(f"peak RSS {rss} KiB: {per_row:.1f} bytes per row")
    assert per_row < 45, f"replay --out: {per_row:.1f} bytes per row (peak RSS {rss} KiB)"
