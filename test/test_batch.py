"""``uav-prognosis batch``: inputs, a real Dask cluster (local and an external scheduler + worker), reruns."""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

import pytest

from uav_prognosis import batch as B
from uav_prognosis.cli import main
from uav_prognosis.logs.rosbag import write_battery_bag
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A folder of mixed logs: plain CSVs (one in a sub-folder), a rosbag2, a corrupt file, a non-log."""
    d = tmp_path_factory.mktemp("fleet")
    (d / "sub").mkdir()
    write_plain_csv(d / "a.csv", synthetic_flight(300, 10, seed=1))
    write_plain_csv(d / "sub" / "b.csv", synthetic_flight(300, 10, seed=2))
    write_battery_bag(d / "sub" / "bag", synthetic_flight(300, 10, seed=3))
    (d / "corrupt.ulg").write_bytes(b"ULog\x01\x12\x35\x01" + os.urandom(200))
    (d / "notes.md").write_text("not a log\n")
    return d


def test_discover_files_directories_globs(fleet):
    got = B.discover([fleet])
    names = sorted(p.name for p in got)
    assert names == ["a.csv", "b.csv", "bag", "corrupt.ulg"]  # the bag directory is one log, notes.md none
    assert [p.name for p in B.discover([str(fleet / "**" / "*.csv")])] == ["a.csv", "b.csv"]
    # the same file named twice is one input
    assert len(B.discover([fleet / "a.csv", str(fleet / "*.csv"), fleet])) == 4
    with pytest.raises(B.BatchError, match="no file matches"):
        B.discover([str(fleet / "*.nothing")])


def test_content_hash_is_the_content(tmp_path, fleet):
    shutil.copy(fleet / "a.csv", tmp_path / "copy.csv")
    assert B.content_hash(tmp_path / "copy.csv") == B.content_hash(fleet / "a.csv")
    assert B.content_hash(fleet / "a.csv") != B.content_hash(fleet / "sub" / "b.csv")
    assert len(B.content_hash(fleet / "sub" / "bag")) == 64


def _batch_json(capsys, *args, status=0) -> dict:
    assert main(["batch", *map(str, args), "--json"]) == status
    return json.loads(capsys.readouterr().out)


def test_local_cluster_listens_on_loopback_only():
    psutil = pytest.importorskip("psutil")
    from distributed import Client
    with B.local_cluster(1) as cluster, Client(cluster) as c:
        c.wait_for_workers(1, timeout=60)
        pids = {os.getpid(), *c.run(os.getpid).values()}
        pids |= {p.pid for p in psutil.Process().children(recursive=True)}
        listening = [x for x in psutil.net_connections("inet") if x.status == psutil.CONN_LISTEN and x.pid in pids]
        assert listening and all(x.laddr.ip == "127.0.0.1" for x in listening), listening
        assert 8787 not in {x.laddr.port for x in listening} and "dashboard" not in str(cluster.dashboard_link or "")


def test_batch_local_cluster_rerun_and_force(fleet, tmp_path, capsys):
    out = tmp_path / "out"
    s = _batch_json(capsys, fleet, "--out", out, "--workers", "2", "--capacity-ah", "11", "--cells", "4")
    assert s["flights"] == 3 and s["skipped"] == 0 and s["wall_s"] > 0
    assert [f["path"] for f in s["failed"]] == [str(fleet / "corrupt.ulg")]
    assert "\n" not in s["failed"][0]["error"] and s["failed"][0]["error"]
    # every flight is exactly what replay gives for that log with the same options
    assert main(["replay", str(fleet / "sub" / "b.csv"), "--capacity-ah", "11", "--cells", "4", "--json"]) == 0
    ref = json.loads(capsys.readouterr().out)
    digest = B.content_hash(fleet / "sub" / "b.csv")
    got = json.loads((B.flight_dir(out, digest) / "summary.json").read_text())
    assert got["predictions"] == ref["predictions"] and got["final_soc"] == ref["final_soc"]
    # rerun: done logs are skipped, the corrupt one is tried again
    s2 = _batch_json(capsys, fleet, "--out", out, "--workers", "1", "--capacity-ah", "11", "--cells", "4")
    assert (s2["flights"], s2["skipped"], len(s2["failed"])) == (0, 3, 1)
    # other options redo them, and so does --force
    s3 = _batch_json(capsys, fleet, "--out", out, "--workers", "1", "--capacity-ah", "10", "--cells", "4")
    assert (s3["flights"], s3["skipped"]) == (3, 0)
    s4 = _batch_json(capsys, fleet / "a.csv", "--out", out, "--workers", "1", "--capacity-ah", "10",
                     "--cells", "4", "--force")
    assert (s4["flights"], s4["skipped"]) == (1, 0)


def test_batch_no_capacity_is_a_recorded_failure(fleet, tmp_path, capsys):
    s = _batch_json(capsys, fleet / "a.csv", fleet / "corrupt.ulg", "--out", tmp_path / "o", "--workers", "1",
                    status=1)
    errs = {pathlib.Path(f["path"]).name: f["error"] for f in s["failed"]}
    assert s["flights"] == 0 and "capacity" in errs["a.csv"] and "corrupt.ulg" in errs


def _wait_for(cond, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r = cond()
        if r:
            return r
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_batch_against_an_external_scheduler_and_worker(fleet, tmp_path, capsys):
    """A real ``dask scheduler`` and ``dask worker`` as separate processes, loopback only, no dashboard."""
    dask = pathlib.Path(sys.executable).with_name("dask")
    if not dask.exists():
        pytest.skip("the dask command line (distributed) is not installed")
    sched_file = tmp_path / "scheduler.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    procs = []
    try:
        procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--no-dashboard", "--scheduler-file", str(sched_file)],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait_for(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60, "the scheduler file")
        addr = json.loads(sched_file.read_text())["address"]
        assert addr.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen([str(dask), "worker", addr, "--host", "127.0.0.1", "--nthreads", "1",
                                       "--nworkers", "1", "--no-dashboard"],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(1, timeout=60)
            workers = c.scheduler_info()["workers"]
            assert all(w.startswith("tcp://127.0.0.1:") for w in workers)
            pids = set(c.run(os.getpid).values())
        assert os.getpid() not in pids  # the work runs in the separate worker process
        s = _batch_json(capsys, fleet, "--out", tmp_path / "out", "--scheduler", addr,
                        "--capacity-ah", "11", "--cells", "4")
        assert s["flights"] == 3 and len(s["failed"]) == 1
        assert len(list((tmp_path / "out" / B.FLIGHTS_DIR).glob("*/summary.json"))) == 3
        for p in procs:
            assert p.poll() is None, "a dask process died"
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_bad_scheduler_address_is_one_error_line(fleet, tmp_path, capsys):
    assert main(["batch", str(fleet / "a.csv"), "--out", str(tmp_path / "o"), "--scheduler",
                 "tcp://127.0.0.1:9", "--capacity-ah", "11"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --scheduler tcp://127.0.0.1:9: cannot connect") and err.count("\n") == 1


def _outputs(out: pathlib.Path) -> dict:
    """Every flight's summary, record units and the logbook states of a batch folder (no wall-clock fields)."""
    got = {}
    for p in sorted((out / B.FLIGHTS_DIR).glob("*/summary*.json")):
        got[f"{p.parent.name}/{p.name}"] = json.loads(p.read_text())
    for p in sorted((out / B.FLIGHTS_DIR).glob("*/record.json")):
        units = json.loads(p.read_text())["units"]
        got[f"{p.parent.name}/units"] = [{k: v for k, v in u.items() if k != "cpu_s"} for u in units]
    for p in sorted((out / "logbook").glob("*.json")):
        got[f"logbook/{p.name}"] = json.loads(p.read_text())
    return got


def test_logs_per_task_do_not_change_the_results(fleet, tmp_path):
    """Several logs per task (a logbook chain's consecutive flights in one task, the next segment after it)
    give the very outputs of one log per task, and a chain split across segments carries its state."""
    from distributed import Client
    logs = tmp_path / "logs"
    shutil.copytree(fleet, logs)
    for k, hours in enumerate((2, 0, 3, 1, 4)):  # one pack's five flights, named against their time order
        log = synthetic_flight(240, 10, seed=10 + k, t0_s=1.7e9 + 3600 * hours)
        log.info["pack_id"] = "p1"
        write_battery_bag(logs / f"p1_{k}", log)
    opts = {"capacity_ah": 11.0, "cells": 4, "reports": False, "mcap": False}
    with B.local_cluster(2) as cluster, Client(cluster) as c:
        c.wait_for_workers(2, timeout=60)
        one = B.run_batch([logs], tmp_path / "one", opts, client=c, chunk=1)
        three = B.run_batch([logs], tmp_path / "three", opts, client=c, chunk=3)
    assert (one.flights, len(one.failed)) == (three.flights, len(three.failed)) == (8, 1)
    a, b = _outputs(tmp_path / "one"), _outputs(tmp_path / "three")
    assert len(a) == 2 * 8 + 1 and a == b
    st = json.loads((tmp_path / "three" / "logbook" / "p1.json").read_text())
    assert st["flights"] == 5  # the chain went through both segments (3 + 2 flights)


@pytest.mark.parametrize("extra", [["--model"], ["--power-profile", "PROFILE"]])
def test_batch_model_and_power_profile_run_replays_predictors(fleet, tmp_path, capsys, extra):
    """``batch --model``/``--power-profile`` as ``replay`` with them: WLS 1 and 2, model (and model_profile);
    they used to keep the configured WLS order only (``--model``: no wls1; ``--power-profile``: no model)."""
    prof = tmp_path / "profile.csv"
    prof.write_text("t_s,power_w\n0,300\n600,300\n")
    extra = [str(prof) if x == "PROFILE" else x for x in extra]
    src, opts = fleet / "a.csv", {"capacity_ah": 11.0, "cells": 4, "reports": False, "mcap": False}
    opts.update({"model": True} if extra == ["--model"] else {"power_profile": str(prof)})
    rec = B.scan_flight(str(src), B.content_hash(src), opts, str(tmp_path / "o"), "k")["record"]
    assert rec["ok"], rec
    got = json.loads(next((tmp_path / "o").rglob("summary.json")).read_text())
    assert main(["replay", str(src), "--capacity-ah", "11", "--cells", "4", "--json", *extra]) == 0
    want = json.loads(capsys.readouterr().out)
    labels = lambda s: sorted({(p["method"], p["order"], p.get("predictor")) for p in s["predictions"]})  # noqa: E731
    assert labels(got) == labels(want)
    assert [p["fe_s"] for p in got["predictions"]] == [p["fe_s"] for p in want["predictions"]]


def _one_error_line(capsys, argv, expect: str) -> None:
    assert main(argv) == 2
    cap = capsys.readouterr()
    assert cap.err.startswith("error: ") and cap.err.count("\n") == 1 and expect in cap.err, cap.err
    assert "Traceback" not in cap.err and cap.out == ""


@pytest.mark.parametrize("bad, expect", [
    (["--config", "{d}/nothere.yaml"], "nothere.yaml"),
    (["--config", "{d}/bad.yaml"], "not valid YAML"),
    (["--config", "{d}/badvalue.yaml"], "estimator"),
    (["--power-profile", "{d}/nothere.csv"], "nothere.csv"),
    (["--packs", "{d}/nothere.yaml"], "nothere.yaml"),
    (["--workers", "0"], "--workers"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "not allowed with"),
    (["--scheduler", "garbage"], "--scheduler garbage"),
])
def test_bad_options_are_one_error_line_before_any_log(fleet, tmp_path, capsys, bad, expect):
    """Options every log shares are the batch's error (exit 2, one line), not each flight's failure."""
    (tmp_path / "bad.yaml").write_text("estimator: [\n")
    (tmp_path / "badvalue.yaml").write_text("estimator:\n  kind: nosuchfilter\n")
    out = tmp_path / "o"
    _one_error_line(capsys, ["batch", str(fleet / "a.csv"), "--out", str(out), "--capacity-ah", "11",
                             *[x.format(d=tmp_path) for x in bad]], expect)
    assert not (out / B.FLIGHTS_DIR).exists()  # stopped before any log


def test_bad_inputs_are_one_error_line(fleet, tmp_path, capsys):
    _one_error_line(capsys, ["batch", str(tmp_path / "nothere.csv"), "--out", str(tmp_path / "o")],
                    "no such file or directory")
    (tmp_path / "empty").mkdir()
    _one_error_line(capsys, ["batch", str(tmp_path / "empty"), "--out", str(tmp_path / "o")], "no logs found")
    _one_error_line(capsys, ["batch", str(tmp_path / "*.nothing"), "--out", str(tmp_path / "o")], "no file matches")


def test_batch_without_the_fleet_extra_is_one_error_line(fleet, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed: find_spec gives None
    _one_error_line(capsys, ["batch", str(fleet / "a.csv"), "--out", str(tmp_path / "o")], "uav_prognosis[fleet]")


def test_an_unreadable_directory_is_one_error_line(fleet, tmp_path):
    """A folder batch cannot list stops it with one error line (not silently left out)."""
    d = tmp_path / "logs"
    shutil.copytree(fleet, d)
    (d / "sub").chmod(0)
    cmd = [sys.executable, "-m", "uav_prognosis.cli", "batch", str(d), "--out", str(tmp_path / "o")]
    if os.geteuid() == 0:  # root reads any folder: run without the capabilities that let it
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root and no setpriv to drop CAP_DAC_READ_SEARCH")
        cmd = [setpriv, "--bounding-set=-dac_override,-dac_read_search", *cmd]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    finally:
        (d / "sub").chmod(0o755)
    assert r.returncode == 2, r
    assert r.stderr == f"error: {d / 'sub'}: cannot read the directory (Permission denied)\n"


def test_batch_writes_what_replay_out_writes_per_flight(fleet, tmp_path, capsys):
    """Per flight: timeseries.csv and the results bag (MCAP, ros2msg schemas) exactly as ``replay --out``;
    ``--no-mcap`` leaves the bag out, as replay's does; a flight redone without it has none left."""
    log = fleet / "sub" / "b.csv"
    args = ["--capacity-ah", "11", "--cells", "4"]
    assert main(["replay", str(log), *args, "--out", str(tmp_path / "r"), "--no-figures"]) == 0
    capsys.readouterr()
    s = _batch_json(capsys, log, "--out", tmp_path / "b", "--workers", "1", *args)
    assert s["flights"] == 1
    d = B.flight_dir(tmp_path / "b", B.content_hash(log))
    ref, got = tmp_path / "r", d
    assert (got / "timeseries.csv").read_bytes() == (ref / "timeseries.csv").read_bytes()
    (rm,) = (ref / "results").glob("*.mcap")
    (gm,) = (got / "results").glob("*.mcap")
    assert gm.name == rm.name and gm.stat().st_size > 100_000
    from mcap.reader import make_reader

    def messages(p):
        with open(p, "rb") as f:
            r = make_reader(f)
            return [(c.topic, s.name, m.log_time, m.data) for s, c, m in r.iter_messages(log_time_order=True)]
    a, b = messages(rm), messages(gm)
    assert len(a) > 1000 and a == b
    assert {"/battery_state", "/battery_estimate", "/flight_endurance", "/prognosis/prediction"} <= {t for t, *_ in b}
    # --no-mcap (and --force to redo the flight): no results bag, the rest as before
    s = _batch_json(capsys, log, "--out", tmp_path / "b", "--workers", "1", *args, "--no-mcap", "--force")
    assert s["flights"] == 1 and not (d / "results").exists() and (d / "timeseries.csv").exists()
    assert (d / "summary.json").exists() and (d / "report.html").exists()
