"""config/foxglove_layout.json opened in the real Foxglove Studio (1.48's open-source core,
@foxglove/studio-base, ``make foxglove``) in headless Chromium, on the results MCAP of ``replay`` of a
real DJI flight served over HTTP on 127.0.0.1 (Studio's "remote file" data source, Range requests), and
the layout of ``layouts --namespace /uav1`` on a recording of the real nodes flying that flight as /uav1.

tools/foxglove/harness.js renders Studio's ``App`` with the layout preselected and the playhead at
the recording's end, and POSTs what every panel shows; the checks come from the layout itself: each
enabled plot path shows, in its legend, the value of its topic's last message as read here from the
MCAP with mcap_ros2 (the message path's filter and field applied); the Raw Messages panel shows the
last event, the diagnostics panel the last statuses (a replay has none: it waits for them); Studio
found every topic the layout names and no problem with the recording; no console error;
migrateLayout left the layout as written.  A misspelled field or topic fails the same checks.
"""
from __future__ import annotations

import argparse
import copy
import datetime
import http.server
import importlib.util
import json
import math
import pathlib
import re
import shutil
import subprocess
import threading
import time

import pytest

from uav_prognosis.cli import main

REPO = pathlib.Path(__file__).resolve().parents[1]
FLIGHT = REPO.parent / "shared" / "data" / "flights" / "dji_phantom3" / "phantom3_1.csv"
BROWSER = next(filter(None, map(shutil.which, ("chromium", "chromium-browser", "google-chrome"))), None)
mcap_reader = pytest.importorskip("mcap.reader")
mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")
pytestmark = [pytest.mark.skipif(BROWSER is None, reason="no headless browser: install Debian's chromium "
                                                         "(apt-get install chromium; .ci/run does)"),
              pytest.mark.skipif(shutil.which("npm") is None,
                                 reason="npm not found: Foxglove Studio's core cannot be installed")]
_spec = importlib.util.spec_from_file_location("install_foxglove", REPO / "scripts" / "install_foxglove.py")
install_foxglove = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(install_foxglove)

PATH_RE = re.compile(r"^(/[^.{]+)(?:\{(\w+)==([^}]+)\})?\.([\w.]+)$")


@pytest.fixture(scope="module")
def studio():
    return install_foxglove.install()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """The results MCAP of ``replay`` of a real Phantom 3 flight, with the default options."""
    out = tmp_path_factory.mktemp("fox") / "out"
    assert main(["replay", str(FLIGHT), "--out", str(out), "--no-figures"]) == 0
    (mcap,) = (out / "results").glob("*.mcap")
    return mcap


def _messages(mcap: pathlib.Path) -> dict[str, list[tuple[int, int, object]]]:
    """topic -> [(log time, header stamp or log time, decoded message)], from the file's own schemas."""
    got: dict[str, list] = {}
    with open(mcap, "rb") as f:
        r = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        for _s, ch, m, dec in r.iter_decoded_messages():
            st = getattr(getattr(dec, "header", None), "stamp", None)
            stamp = st.sec * 10**9 + st.nanosec if st is not None else m.log_time
            got.setdefault(ch.topic, []).append((m.log_time, stamp, dec))
    return got


def _field(msg, dotted: str):
    for part in dotted.split("."):
        msg = getattr(msg, part)
    return msg


def _matches(value, literal: str) -> bool:
    if literal in ("true", "false"):
        return value is (literal == "true")
    try:
        return value == float(literal)
    except ValueError:
        return str(value) == literal.strip("\"'")


def _last(msgs, t_end_ns: int) -> list:
    """The messages of ``msgs`` ([(time, message)]) at the latest time at or before ``t_end_ns``: Studio
    shows one of them (several share it when a sim clock stood still at the end of the flight)."""
    msgs = [m for m in msgs if m[0] <= t_end_ns]
    t = max((m[0] for m in msgs), default=None)
    return [m for tm, m in msgs if tm == t]


def expected_values(path: dict, got: dict, t_end_ns: int) -> list:
    """The values Studio's legend may show for a plot path at the playhead ``t_end_ns``: the last
    message's on the path's time axis (header stamp or receive time); [] if there is none."""
    m = PATH_RE.match(path["value"])
    assert m, f"message path not understood by the test: {path['value']}"
    topic, key, literal, field = m.groups()
    header = path.get("timestampMethod") == "headerStamp"
    pts = [(stamp if header else log, dec) for log, stamp, dec in got.get(topic, [])
           if key is None or _matches(getattr(dec, key), literal)]
    try:
        return [_field(dec, field) for dec in _last(pts, t_end_ns)]
    except AttributeError:  # no such field
        return []


def _same(shown: str, want) -> bool:
    if isinstance(want, float) and math.isnan(want):
        return shown == "NaN"
    return shown != "NaN" and math.isclose(float(shown), float(want), rel_tol=1e-9, abs_tol=1e-12)


class _Handler(http.server.BaseHTTPRequestHandler):
    files: dict[str, pathlib.Path] = {}
    node_modules: pathlib.Path
    reports: list[dict]

    def log_message(self, *_a):
        pass

    def _file(self) -> pathlib.Path | None:
        p = self.path.split("?")[0]
        if p in self.files:
            return self.files[p]
        if p.startswith("/node_modules/"):
            f = (self.node_modules / p[len("/node_modules/"):]).resolve()
            if self.node_modules.resolve() in f.parents and f.is_file():
                return f
        return None

    def do_GET(self):  # noqa: N802 (http.server's name)
        f = self._file()
        if f is None:
            self.send_error(404)
            return
        data = f.read_bytes()
        rng = re.match(r"bytes=(\d+)-(\d*)$", self.headers.get("Range", ""))
        if rng:  # Studio reads a remote MCAP by ranges (summary first, then the chunks it needs)
            a = int(rng.group(1))
            b = int(rng.group(2)) if rng.group(2) else len(data) - 1
            body = data[a:b + 1]
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {a}-{a + len(body) - 1}/{len(data)}")
        else:
            body = data
            self.send_response(200)
        types = {".js": "text/javascript", ".html": "text/html", ".json": "application/json",
                 ".wasm": "application/wasm", ".css": "text/css"}
        self.send_header("Content-Type", types.get(f.suffix, "application/octet-stream"))
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        try:
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):  # Studio cancels its probe GET of the MCAP
            pass

    def do_POST(self):  # noqa: N802
        n = int(self.headers.get("Content-Length", 0))
        self.reports.append(json.loads(self.rfile.read(n)))
        self.send_response(204)
        self.end_headers()


def _rfc3339(ns: int) -> str:
    s, frac = divmod(ns, 10**9)
    return datetime.datetime.fromtimestamp(s, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S") + f".{frac:09d}Z"


def open_in_studio(studio: pathlib.Path, layout: dict, mcap: pathlib.Path, tmp_path: pathlib.Path, t_end_ns: int,
                   done, timeout_s: float = 50.0) -> list[dict]:
    """Every report harness.js POSTed while Studio showed ``layout`` on ``mcap`` with the playhead at
    ``t_end_ns``, until ``done(reports)`` or ``timeout_s``."""
    (tmp_path / "layout.json").write_text(json.dumps(layout))
    handler = type("H", (_Handler,), {
        "files": {"/": REPO / "tools/foxglove/harness.html", "/harness.js": REPO / "tools/foxglove/harness.js",
                  "/layout.json": tmp_path / "layout.json", "/" + mcap.name: mcap},
        "node_modules": studio / "node_modules", "reports": []})
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{srv.server_address[1]}"
    url = f"{base}/?ds=remote-file&ds.url={base}/{mcap.name}&layoutId=uav_prognosis&time={_rfc3339(t_end_ns)}"
    log = open(tmp_path / "chromium.log", "w")
    browser = subprocess.Popen([BROWSER, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                "--disable-extensions", "--window-size=1600,1000", "--remote-debugging-port=0",
                                f"--user-data-dir={tmp_path / 'chromium-profile'}", url],
                               stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and browser.poll() is None and not done(handler.reports):
            time.sleep(0.2)
        assert browser.poll() is None, f"chromium exited: {(tmp_path / 'chromium.log').read_text()[-2000:]}"
        return list(handler.reports)
    finally:
        browser.terminate()
        try:
            browser.wait(10)
        except subprocess.TimeoutExpired:
            browser.kill()
            browser.wait()
        log.close()
        srv.shutdown()
        srv.server_close()


def _tile(report: dict, panel_id: str) -> str | None:
    for t in report["tiles"]:
        if t["id"] == panel_id:
            return t["text"]
    return None


def _legend(text: str, label: str) -> str | None:
    """The value line under ``label`` in a plot legend (None when the legend shows no value)."""
    lines = [ln.strip() for ln in text.splitlines()]
    if label not in lines:
        return None
    nxt = lines[lines.index(label) + 1:lines.index(label) + 2]
    return nxt[0] if nxt and re.fullmatch(r"-?(\d[\d.e+-]*|NaN|Infinity)", nxt[0]) else None


def problems(layout: dict, report: dict, got: dict, t_end_ns: int) -> list[str]:
    """What the rendered layout gets wrong, panel by panel (empty: every panel shows its data)."""
    out = []
    if report["migrated"] is None:
        return ["migrateLayout failed"] + report["errors"]
    if report["migrated"]["configById"] != layout["configById"] or report["migrated"]["layout"] != layout["layout"]:
        out.append("migrateLayout changed the layout")
    out += [e for e in report["errors"] if not e.startswith("warn:")]
    topics_found = set(re.findall(r"^(/\S+)$", report["body"], re.M))  # the data source's topic list
    badge = re.search(r"^Problems\n(\d+)$", report["body"], re.M)  # the sidebar's count of player problems
    if badge:
        out.append(f"Studio lists {badge.group(1)} problem(s) with the recording")
    for pid, cfg in layout["configById"].items():
        text = _tile(report, pid)
        if text is None:
            out.append(f"{pid}: panel not rendered")
            continue
        kind = pid.split("!")[0]
        if cfg.get("title") and next(t["title"] for t in report["tiles"] if t["id"] == pid) != cfg["title"]:
            out.append(f"{pid}: title {cfg['title']!r} not shown")
        if kind == "Plot":
            for p in cfg["paths"]:
                topic = PATH_RE.match(p["value"]).group(1) if PATH_RE.match(p["value"]) else p["value"]
                if topic not in topics_found:
                    out.append(f"{pid}: {topic} not among the recording's topics in Studio")
                if not p.get("enabled", True):
                    continue
                want = expected_values(p, got, t_end_ns)
                shown = _legend(text, p["label"])
                if not want or shown is None:
                    out.append(f"{pid}: {p['value']}: legend shows {shown!r}, the recording {want!r}")
                elif not any(_same(shown, w) for w in want):
                    out.append(f"{pid}: {p['value']}: legend {shown} != {want} in the recording")
        elif kind == "RawMessages":
            topic = re.split(r"[.{]", cfg["topicPath"])[0]
            if topic not in topics_found:
                out.append(f"{pid}: {topic} not among the recording's topics in Studio")
            if not re.search(r" @ \d+\.\d+ sec", text):  # the panel's header over a message it shows
                out.append(f"{pid}: shows no message: {text[:200]!r}")
                continue
            def strings(m):
                return [v for f in getattr(m, "__slots__", ()) if isinstance(v := getattr(m, f), str) and v]
            last = _last([(log, dec) for log, _, dec in got[topic]], t_end_ns)
            if not all(strings(m) for m in last):
                out.append(f"{pid}: the test found no text field to look for in {topic}")
            elif not any(all(json.dumps(v) in text for v in strings(m)) for m in last):
                out.append(f"{pid}: the last message's text ({strings(last[-1])}) not shown: {text[:300]!r}")
        elif kind == "DiagnosticSummary":
            topic = cfg["topicToRender"]
            diag = [t for t, msgs in got.items() if type(msgs[0][2]).__name__ == "DiagnosticArray"]
            if not diag:  # a replay has no /diagnostics (the live nodes' status): the panel can only wait
                if f"Waiting for {topic} messages" not in text:
                    out.append(f"{pid}: {text[:200]!r}")
                continue
            if topic not in topics_found:
                out.append(f"{pid}: {topic} not among the recording's topics in Studio")
            # at the playhead: the statuses of the last DiagnosticArray (hardware_id: name, then message)
            last = _last([(log, dec) for log, _, dec in got.get(topic, [])], t_end_ns)
            if not any(all(f"{st.hardware_id}: {st.name}" in text and st.message in text for st in d.status)
                       for d in last):
                out.append(f"{pid}: the last statuses on {topic} (the recording's diagnostics: {diag}) not shown: "
                           f"{text[:300]!r}")
        else:
            out.append(f"{pid}: no check for this panel type")
    return out


def _run(studio, layout, mcap, tmp_path, expect_ok=True, timeout_s=50.0, truth=None):
    """(problems, last report, wall s) of ``layout`` opened on ``mcap`` (its messages read from ``truth``,
    default ``mcap``). Expecting it to pass, it waits until no problem is left (or the deadline);
    expecting a failure, until nothing has changed for 6 reports (3 s) after Studio listed the topics."""
    got = _messages(truth or mcap)
    t_end = max(m[0] for msgs in got.values() for m in msgs)
    stable = {"n": 0, "last": None}

    def done(reports):
        if not reports:
            return False
        r = reports[-1]
        if not problems(layout, r, got, t_end):
            return True
        key = json.dumps([r["tiles"], r["errors"], r["body"]])
        stable["n"] = stable["n"] + 1 if key == stable["last"] else 0
        stable["last"] = key
        return not expect_ok and stable["n"] >= 6 and re.search(r"^/\S+$", r["body"], re.M) is not None

    t0 = time.monotonic()
    reports = open_in_studio(studio, layout, mcap, tmp_path, t_end, done, timeout_s)
    assert reports, f"harness never reported; chromium log: {(tmp_path / 'chromium.log').read_text()[-2000:]}"
    return problems(layout, reports[-1], got, t_end), reports[-1], time.monotonic() - t0


def _rewrite(mcap: pathlib.Path, dest: pathlib.Path, schema) -> pathlib.Path:
    """``mcap`` copied message by message, each channel's schema text passed through ``schema(topic, text)``."""
    from mcap.writer import Writer
    with open(mcap, "rb") as f, open(dest, "wb") as g:
        r = mcap_reader.make_reader(f)
        w = Writer(g)
        w.start()
        channels = {}
        for sch, ch, m in r.iter_messages(log_time_order=False):
            if ch.id not in channels:
                sid = w.register_schema(sch.name, sch.encoding, schema(ch.topic, sch.data))
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
            w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dest


@pytest.fixture
def vehicle_recording(ros, msg_packages, tmp_path) -> pathlib.Path:
    """phantom3_1 flown as vehicle /uav1 through the real nodes and recorded as ``ros2 bag record`` would
    under sim time: the flight as a bag on /uav1/battery_state (convert's writer) played by bag_player at
    100x into battery_estimator and prognosis under /uav1 (with replay's configuration for the log), and
    every topic they publish, /diagnostics included, recorded as received (CDR) at the /clock time."""
    pytest.importorskip("rclpy")
    msg_packages()  # the typed outputs (uav_prognosis_msgs)
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosidl_runtime_py.utilities import get_message

    from uav_prognosis.layouts import published_topics
    from uav_prognosis.log_replay import prepare
    from uav_prognosis.logs import read_log
    from uav_prognosis.logs.rosbag import write_battery_bag
    from uav_prognosis.nodes.bag_player import BagPlayerNode
    from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode
    from uav_prognosis.nodes.params import values_from_config
    from uav_prognosis.nodes.prognosis import PrognosisNode
    from uav_prognosis.nodes.specs import NODES
    from uav_prognosis.results_mcap import results_typestore
    ns = "/uav1"
    log = read_log(FLIGHT)
    cfg, soc0, _, _ = prepare(log, argparse.Namespace())
    write_battery_bag(tmp_path / "flight", log, "mcap", topic=ns + "/battery_state")
    sim_time = [Parameter("use_sim_time", value=True)]

    def params(node, **extra):
        values = {**values_from_config(cfg, NODES[node].specs()), **extra}
        return [Parameter(k, value=v) for k, v in values.items()] + sim_time
    est = ros.add(BatteryEstimatorNode(context=ros.context, namespace=ns, parameter_overrides=params(
        "battery_estimator", **{"estimator.initial_soc": float(soc0), "input_queue_depth": 2000})))
    pro = ros.add(PrognosisNode(context=ros.context, namespace=ns,
                                parameter_overrides=params("prognosis", input_queue_depth=2000)))
    rec = ros.node("recorder", parameter_overrides=sim_time)
    topics = {n: t if "/msg/" in t else t.replace("/", "/msg/", 1) for n, t in published_topics(ns).items()
              if n.startswith(ns + "/") and "<" not in n and "/sim_propulsion/" not in n}
    topics["/diagnostics"] = "diagnostic_msgs/msg/DiagnosticArray"
    got = []
    qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    for name, typ in topics.items():
        rec.create_subscription(get_message(typ), name, lambda raw, n=name, t=typ: got.append(
            (rec.get_clock().now().nanoseconds, n, t, raw)), qos, raw=True)
    # the prognosis and the recorder hear the first estimate, the recorder both nodes' statuses
    assert ros.spin_until(lambda: rec.count_subscribers(ns + "/battery_estimate") >= 2
                          and rec.count_publishers("/diagnostics") >= 2, 10.0)
    player = ros.add(BagPlayerNode(tmp_path / "flight", rate=100.0, wait_for_subscribers_s=10.0, context=ros.context))
    assert ros.spin_until(lambda: player.done and est.logic.received == len(log), 60.0), (player.played, len(log))
    estimates = lambda: sum(n == ns + "/battery_estimate" for _, n, _, _ in got)  # noqa: E731
    assert ros.spin_until(lambda: pro.logic.received == est.logic.published == estimates(), 10.0)
    n = len(got)  # then one more status report of each node, after everything it published before
    assert ros.spin_until(lambda: {r[1] for r in got[n:]} >= {"/diagnostics"}, 10.0)
    ts, _ = results_typestore()
    w = Writer(tmp_path / "recorded", version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {}
    for t_ns, name, typ, raw in sorted(got, key=lambda r: r[0]):
        if name not in conns:
            conns[name] = w.add_connection(name, typ, typestore=ts)
        w.write(conns[name], t_ns, raw)
    w.close()
    (mcap,) = (tmp_path / "recorded").glob("*.mcap")
    return mcap


def test_layout_opens_in_foxglove_studio_on_a_replayed_flight(studio, results, tmp_path):
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    bad, report, wall = _run(studio, layout, results, tmp_path)
    assert not bad, "\n".join(bad) + f"\n(after {wall:.1f} s)"


def test_a_misspelled_field_or_topic_fails(studio, results, tmp_path):
    """The same checks on a layout with a misspelled field and topic, opened on the recording with one
    schema Studio cannot parse (/remaining_mission_time's): each is reported, nothing else."""
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    wrong = copy.deepcopy(layout)
    fe = wrong["configById"]["Plot!fe"]["paths"]
    fe[0]["value"] = fe[0]["value"].replace(".fe_s", ".fe_sec")  # misspelled field
    wrong["configById"]["RawMessages!events"]["topicPath"] = "/prognosis_events_msg"  # misspelled topic
    broken = _rewrite(results, tmp_path / "broken.mcap", lambda t, data: b"float64 data\nnot a definition"
                      if t == "/remaining_mission_time" else data)
    bad, report, _ = _run(studio, wrong, broken, tmp_path, expect_ok=False, truth=results)
    assert any(".fe_sec" in b and "legend shows None" in b for b in bad), bad
    assert any("RawMessages!events" in b for b in bad), bad
    assert any(re.match(r"Studio lists \d+ problem", b) for b in bad), bad
    assert any("/remaining_mission_time" in b and "problem" in b.lower() for b in bad), bad
    assert any(b.startswith("Plot!rmt") for b in bad), bad
    # everything else in the layout still shows its data
    assert all(re.search(r"\.fe_sec|RawMessages!events|problem|Player|Plot!rmt", b) for b in bad), bad


def test_namespaced_layout_opens_on_that_vehicles_recording(studio, vehicle_recording, tmp_path):
    """``uav-prognosis layouts --namespace /uav1``'s Foxglove layout on the live graph of that vehicle,
    recorded: every panel, the diagnostics too (the nodes' last statuses), shows its data."""
    assert main(["layouts", "--namespace", "/uav1", "--out", str(tmp_path / "layouts")]) == 0
    layout = json.loads((tmp_path / "layouts" / "foxglove_layout.json").read_text())
    assert "/uav1/prognosis/prediction_msg" in json.dumps(layout)
    bad, report, wall = _run(studio, layout, vehicle_recording, tmp_path)
    assert not bad, "\n".join(bad) + f"\n(after {wall:.1f} s)"
