"""Post-flight HTML pages (replay --out, batch --out) opened in a real headless Chromium."""
from __future__ import annotations

import json
import pathlib
import re
import shutil
import subprocess

import pytest

from uav_prognosis.cli import main
from uav_prognosis.logs.rosbag import write_battery_bag
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

SHARED = pathlib.Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "flights" / "dji_phantom3"
pytest.importorskip("plotly", reason="the fleet extra (plotly) is not installed")


def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


BROWSER = _browser()
needs_browser = pytest.mark.skipif(BROWSER is None, reason="no headless browser: install Debian's chromium "
                                                          "(apt-get install chromium; .ci/run does)")


def open_in_browser(page: pathlib.Path, tmp_path) -> tuple[str, str]:
    """(DOM after the scripts ran, browser log) of ``page`` in headless Chromium (no network needed)."""
    r = subprocess.run([BROWSER, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                        f"--user-data-dir={tmp_path / 'chromium-profile'}", "--virtual-time-budget=15000",
                        "--enable-logging=stderr", "--v=0", "--dump-dom", page.resolve().as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout, r.stderr


def console_errors(log: str) -> list[str]:
    # Chromium prints page console messages as "...:CONSOLE(line)] "message", source: ..." and script errors
    # as "Uncaught ..."
    return [ln for ln in log.splitlines() if "CONSOLE" in ln and re.search(r"error|uncaught", ln, re.I)]


def assert_page_shows_plots(dom: str, log: str, plots: list[str]) -> None:
    body = re.search(r"<body([^>]*)>", dom)
    assert body, dom[:500]
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', body.group(1)))
    assert attrs.get("data-errors") == "", attrs
    assert attrs.get("data-plots") == str(len(plots)), attrs
    assert not console_errors(log), console_errors(log)
    for pid in plots:  # plotly drew into every plot's div: its SVG and at least one trace
        m = re.search(rf'<div id="{pid}"[^>]*>(.*?)</div>\s*(?:<div id="plot-|<h2|<script)', dom, re.S)
        assert m, f"{pid} missing"
        inner = m.group(1)
        assert 'class="main-svg"' in inner and ("class=\"trace" in inner or "class='trace" in inner
                                                or "scatterlayer" in inner or "boxlayer" in inner), pid


@pytest.fixture(scope="module")
def flight_csv(tmp_path_factory):
    p = tmp_path_factory.mktemp("html") / "flight.csv"
    write_plain_csv(p, synthetic_flight(900, 10, seed=4))
    return p


def test_replay_report_is_self_contained(flight_csv, tmp_path):
    out = tmp_path / "r"
    assert main(["replay", str(flight_csv), "--capacity-ah", "11", "--cells", "4", "--out", str(out),
                 "--no-figures"]) == 0
    page = (out / "report.html").read_text()
    assert not re.findall(r"<script[^>]+src=", page)  # plotly.js is inside, nothing to fetch
    markup = re.sub(r"<script>.*?</script>", "", page, flags=re.S)  # the page without the inline scripts
    assert not re.findall(r"(?:src|href)=\"https?://", markup) and "<link" not in markup
    assert "Plotly.newPlot" in page and len(page) > 1_000_000
    # the plots are decimated for display, and the page says so (the data files keep every sample)
    rows = sum(1 for _ in open(out / "timeseries.csv")) - 1
    shown = re.search(rf"<th>plotted</th><td>([\d,]+) of {rows:,} samples, evenly spaced", page)
    assert rows > 9000 and shown and int(shown.group(1).replace(",", "")) <= 2000
    s = json.loads((out / "summary.json").read_text())
    assert s["predictions"] and all(f"{p['t_s'] / 60.0}" in page for p in s["predictions"] if p["fe_s"])


@needs_browser
def test_replay_report_opens_in_chromium(flight_csv, tmp_path):
    out = tmp_path / "r"
    assert main(["replay", str(flight_csv), "--capacity-ah", "11", "--cells", "4", "--out", str(out),
                 "--no-figures"]) == 0
    dom, log = open_in_browser(out / "report.html", tmp_path)
    assert_page_shows_plots(dom, log, ["plot-soc", "plot-voltage", "plot-fe", "plot-rmt"])
    assert "threshold events" in dom and "decision threshold crossed" in dom  # the event markers


@needs_browser
@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data/flights/dji_phantom3 absent")
def test_batch_pages_open_in_chromium(tmp_path):
    """batch --out: flight pages sharing DIR/plotly.min.js (a real flight with the log's gauge) and the fleet page."""
    logs = tmp_path / "logs"
    logs.mkdir()
    for k in (7, 4):
        shutil.copy(SHARED / f"phantom3_{k}.csv", logs)
    log = synthetic_flight(300, 10, seed=1, t0_s=1.7e9)
    log.info["pack_id"] = "bag-pack"
    write_battery_bag(logs / "bag", log)
    (tmp_path / "packs.yaml").write_text("'phantom3_*.csv': {pack: P3-B, aircraft: P3}\n")
    out = tmp_path / "out"
    assert main(["batch", str(logs), "--out", str(out), "--workers", "1", "--packs", str(tmp_path / "packs.yaml"),
                 "--json", "--no-progress"]) == 0
    pages = sorted((out / "flights").glob("*/report.html"))
    assert len(pages) == 3 and (out / "plotly.min.js").stat().st_size > 1_000_000
    for page in pages:
        text = page.read_text()
        assert '<script src="../../plotly.min.js">' in text and len(text) < 1_000_000
    p3 = next(p for p in pages if "phantom3_7" in p.read_text())
    dom, blog = open_in_browser(p3, tmp_path)
    assert_page_shows_plots(dom, blog, ["plot-soc", "plot-voltage", "plot-fe", "plot-rmt"])
    assert "log's gauge (percent)" in dom
    dom, blog = open_in_browser(out / "fleet.html", tmp_path)
    assert_page_shows_plots(dom, blog, ["plot-accuracy", "plot-capacity", "plot-resistance"])
    assert "P3-B" in dom and "phantom3_4.csv" in dom and 'href="flights/' in dom
