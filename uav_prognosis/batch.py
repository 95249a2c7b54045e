"""A fleet's logs through the replay pipeline on a Dask ``distributed`` cluster.

``run_batch(inputs, out, options, ...)`` finds the logs (files, directories searched
recursively for every format ``replay`` reads, globs), replays each one with the same
defaults and options as ``uav-prognosis replay`` (the options are the replay command's,
as a plain dict, see :func:`replay_options`), on a local cluster (``workers`` processes
bound to 127.0.0.1, no dashboard) or an existing scheduler, and writes per flight
``DIR/flights/<hash>/`` (``record.json``, ``summary.json``) plus the tables.

A log that fails (corrupt, no battery data, no capacity) is recorded with its one-line
error (``DIR/failed.json``) and the batch goes on.  A rerun with the same ``DIR`` skips
the logs already done: same content (SHA-256 of the file, or of every file of a bag
directory) and same replay options; ``force`` redoes them.

The work per log is independent; a Dask task takes a few logs (up to :data:`CHUNK_MAX`,
a logbook chain's consecutive flights in order) to keep the per-task cost of Dask small, and
the logs are hashed while the first tasks run.  Results come back as small
dicts (the arrays stay on the worker, which writes the flight's files itself: the
workers must see ``DIR`` under the same path, true for a local cluster and for a
cluster on a shared filesystem).
"""
from __future__ import annotations

import glob
import hashlib
import itertools
import json
import os
import pathlib
import shutil
import sys
import time
from dataclasses import dataclass, field

#: file name endings of the formats replay reads (directory search); a rosbag2 directory is one log
LOG_SUFFIXES = (".ulg", ".bin", ".log", ".csv", ".db3", ".mcap")
#: options of ``replay`` that change a flight's result (the rerun key)
REPLAY_OPTIONS = ("format", "topic", "instance", "battery", "columns", "config", "capacity_ah", "capacity_rel_std", "cells", "chemistry",
                  "initial_soc", "svt_v_per_cell", "threshold_soc", "model", "power_profile")
FLIGHTS_DIR = "flights"
#: most logs per Dask task: a task costs a few ms of scheduler and worker CPU (messages, transitions)
#: against about 150 ms per 20-min log; a few logs per task make that negligible, while enough tasks
#: stay to balance the workers at the end (:func:`chunk_size`)
CHUNK_MAX = 4


class BatchError(ValueError):
    """The batch as asked cannot run (no inputs, bad scheduler address); one line."""


# ------------------------------------------------------------------ inputs

def _is_bag_dir(p: pathlib.Path) -> bool:
    from .logs.rosbag import is_bag
    return p.is_dir() and is_bag(p)


def _unreadable(e: OSError):
    raise BatchError(f"{e.filename}: cannot read the directory ({e.strerror or e})")


def _walk(root: pathlib.Path, exclude: pathlib.Path | None):
    """Logs under a directory: rosbag2 directories whole, files by their ending; a directory that
    cannot be listed stops the batch (:class:`BatchError`) rather than being left out unsaid."""
    for d, dirs, files in os.walk(root, onerror=_unreadable):
        dp = pathlib.Path(d)
        if exclude is not None and (dp == exclude or exclude in dp.parents):
            dirs[:] = []
            continue
        if _is_bag_dir(dp) and dp != root:
            dirs[:] = []
            yield dp
            continue
        if _is_bag_dir(dp):  # the root itself is a bag
            dirs[:] = []
            yield dp
            continue
        dirs[:] = sorted(x for x in dirs if not x.startswith("."))
        for f in sorted(files):
            if f.lower().endswith(LOG_SUFFIXES) and not f.startswith("."):
                yield dp / f


def discover(inputs, exclude=None) -> list[pathlib.Path]:
    """Every log named by ``inputs`` (files, directories, globs), each once, in a stable order."""
    exclude = pathlib.Path(exclude).resolve() if exclude else None
    seen: set[pathlib.Path] = set()
    found: list[pathlib.Path] = []
    for item in inputs:
        s = str(item)
        matches = [pathlib.Path(m) for m in sorted(glob.glob(s, recursive=True))] if glob.has_magic(s) \
            else [pathlib.Path(s)]
        if not matches:
            raise BatchError(f"{s}: no file matches")
        for m in matches:
            if not m.exists():
                raise BatchError(f"{m}: no such file or directory")
            cands = _walk(m.resolve(), exclude) if m.is_dir() else [m.resolve()]
            for c in cands:
                if c not in seen:
                    seen.add(c)
                    found.append(c)
    return found


def content_hash(path) -> str:
    """SHA-256 of a file, or of a bag directory's files (relative names and contents)."""
    p = pathlib.Path(path)
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(f for f in p.rglob("*") if f.is_file())
    for f in files:
        if p.is_dir():
            h.update(str(f.relative_to(p)).encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def replay_options(ns) -> dict:
    """The replay options of a parsed command line (or any object with those attributes)."""
    return {k: getattr(ns, k, None) for k in REPLAY_OPTIONS}


def check_options(opts: dict) -> None:
    """The options every log shares, checked once before any log (a bad ``--config`` or
    ``--power-profile`` is the batch's error, not every flight's): raises ParameterError/ValueError."""
    from .core.params import load_config
    if opts.get("config"):
        load_config(opts["config"])
    if opts.get("power_profile"):
        from .core.power_profile import PowerProfile
        PowerProfile.from_csv(opts["power_profile"])


def options_key(opts: dict) -> str:
    """A fingerprint of the options and of the files they name (a changed --config redoes the flights)."""
    d = dict(opts)
    for k in ("config", "power_profile"):
        if d.get(k):
            try:
                d[k + "_sha256"] = content_hash(d[k])
            except OSError:
                pass
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ------------------------------------------------------------------ the work per log

def one_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    text = msg[0] if msg else ""
    from .cli import UserError
    from .core.params import ParameterError
    if isinstance(e, (UserError, ParameterError, ValueError, OSError)) and text:
        return text
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def flight_dir(out, digest: str) -> pathlib.Path:
    return pathlib.Path(out) / FLIGHTS_DIR / digest[:16]


def _atomic_write(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _read(path: str, opts: dict, battery=None):
    from .logs import read_log
    return read_log(path, opts.get("format"), opts.get("topic"), opts.get("instance"), opts.get("columns"),
                    opts.get("battery") if battery is None else str(battery))


def pack_key(log):
    """Which pack of a log with several: the ULog/DataFlash instance, the bag's pack id, else None."""
    return log.info.get("instance", log.info.get("pack"))


def _read_packs(path: str, opts: dict) -> tuple[list, bool]:
    """The log's packs (every one unless ``instance``/``battery`` picks one), and whether there are several."""
    first = _read(path, opts)
    logs = [first]
    if opts.get("instance") is None and opts.get("battery") is None:
        others = first.info.get("instances") or first.info.get("packs") or []
        for key in others:
            if key != pack_key(first):
                logs.append(_read(path, opts, key))
    multi = len(logs) > 1
    if multi:  # the note about the other packs is answered by replaying them all
        for log in logs:
            _drop_choice_note(log)
    return logs, multi


def _drop_choice_note(log) -> None:
    log.warnings[:] = [w for w in log.warnings if "(choose with --" not in w]


def _suffix(key) -> str:
    import re
    return "_" + re.sub(r"[^A-Za-z0-9.-]+", "_", str(key))


def _unit_info(log, path, digest, mapping) -> dict:
    from .fleet import identity
    aircraft, pack, src = identity(log, path, digest, mapping)
    return {"instance": pack_key(log), "pack_id": pack, "aircraft_id": aircraft,
            "t_start": float(log.t0_s), "epoch": bool(log.t0_is_epoch)}


def _process(log, multi: bool, path: str, digest: str, opts: dict, out: str, mapping, state,
             logbook: bool = False) -> dict:
    """Replay one pack of one log; write its files; its unit result.

    With ``logbook`` (a pack with an identity, batch's default) the flight runs as
    ``replay --health-in STATE --health-out NEXT`` would (the health filter, ekf_health), from the
    pack's state ``state`` (:mod:`uav_prognosis.logbook`); its unit carries the state after it.
    """
    import math
    from types import SimpleNamespace

    from .fleet import flight_row
    from .log_replay import prepare, replay_log
    from .logbook import between_flights, state_digest
    from .report import dumps
    unit = _unit_info(log, path, digest, mapping) | {"health_in_digest": state_digest(state), "health_out": state}
    try:
        cfg0, soc0, notes, src = prepare(log, SimpleNamespace(**opts))
        cfg = cfg0
        use_lb = bool(logbook and unit["pack_id"])
        if use_lb and cfg.estimator.kind != "ekf_health":
            cfg = cfg.with_overrides({"estimator": {"kind": "ekf_health"}})
            notes.append("logbook: estimator ekf_health (the health filter), as replay --health-in/--health-out")
        seed = between_flights(state, log.t0_s, log.t0_is_epoch) if use_lb else None
        log.warnings.extend(notes)
        predictors = None  # replay's: WLS orders 1 and 2 and the model (``--model`` is kept, a no-op, as replay's)
        if opts.get("power_profile"):  # and replay --power-profile's: those plus model_profile
            from .core.power_profile import PowerProfile
            from .core.predictor_base import build_predictors
            predictors = build_predictors(cfg, ["wls1", "wls2", "model", "model_profile"],
                                          power_profile=PowerProfile.from_csv(opts["power_profile"]))
        run, s = replay_log(log, cfg, soc0, None, predictors, seed)
        s["sources"] = src
        out_state = None
        est = getattr(run, "estimator", None)
        if use_lb and hasattr(est, "save_state"):
            out_state = est.save_state(t_end_s=log.t0_s + log.duration_s, t_end_is_epoch=log.t0_is_epoch,
                                       pack_id=unit["pack_id"])
        s["logbook"] = {"pack_id": unit["pack_id"], "health_in": seed, "health_out": out_state,
                        "soc_carried": getattr(est, "carried_soc", None) if seed else None}
        row = flight_row(log, cfg, run, s, path=path, sha256=digest, mapping=mapping, health=run.health,
                         nominal=cfg0, logbook=out_state)
        row["capacity_prior_ah"] = float(seed["capacity_ah"]) if seed else math.nan
        d = flight_dir(out, digest)
        d.mkdir(parents=True, exist_ok=True)
        sfx = _suffix(unit["instance"]) if multi else ""
        _atomic_write(d / f"summary{sfx}.json", dumps(s) + "\n")
        if opts.get("reports", True):
            from .html_report import PLOTLY_JS_NAME, flight_page
            js = "inline" if opts.get("standalone_reports") else f"../../{PLOTLY_JS_NAME}"
            _atomic_write(d / f"report{sfx}.html", flight_page(log, cfg, run, s, js=js))
            row["report"] = f"{FLIGHTS_DIR}/{d.name}/report{sfx}.html"
        _write_flight_data(d, sfx, log, cfg, run, s, opts)
        unit.update(ok=True, row=row, health_out=out_state if out_state is not None else state)
    except Exception as e:  # noqa: BLE001 - one bad log must not stop the batch
        unit.update(ok=False, error=(f"pack {unit['instance']}: " if multi else "") + one_line(e))
    return unit


def _write_flight_data(d: pathlib.Path, sfx: str, log, cfg, run, s: dict, opts: dict) -> None:
    """What ``replay --out`` writes besides its summary and page: ``timeseries.csv``, the results bag
    ``results/`` (unless ``mcap`` is off, as ``replay --no-mcap``) and, with ``figures``, replay's
    figures (in the flight folder; ``figures_<pack>/`` for a log of several packs)."""
    from .log_replay import GAUGE_LABEL
    from .report import write_timeseries
    from .run_report import replay_report
    rep = replay_report(log, cfg, run, s, mcap=False, gauge_label=GAUGE_LABEL)
    tmp = d / f".timeseries{sfx}.csv.tmp"
    write_timeseries(tmp, rep.columns)
    os.replace(tmp, d / f"timeseries{sfx}.csv")
    bag = d / f"results{sfx}"
    if opts.get("mcap", True):
        from .results_mcap import write_results_bag
        holder = d / f".results{sfx}.new"  # the bag's own name inside: rosbag2 names its file after its folder
        shutil.rmtree(holder, ignore_errors=True)
        write_results_bag(holder / bag.name, log, cfg, run, s)
        _replace_dir(holder / bag.name, bag)
        holder.rmdir()
    elif bag.exists():  # a flight redone without: no results bag of an earlier run beside the new summary
        shutil.rmtree(bag)
    if opts.get("figures"):
        from . import figures
        fd = d / f"figures{sfx}" if sfx else d
        fd.mkdir(exist_ok=True)
        figures.write_all(fd, **rep.figures)


def _replace_dir(new: pathlib.Path, target: pathlib.Path) -> None:
    """``new`` renamed to ``target``, an existing ``target`` (an earlier run's) removed."""
    if target.exists():
        old = target.with_name(f".{target.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.rename(target, old)
        os.rename(new, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(new, target)


def _record(path, digest, key, units, error=None) -> dict:
    rec = {"path": str(path), "sha256": digest, "options_key": key, "units": units}
    errs = [u["error"] for u in units if not u.get("ok")] + ([error] if error else [])
    rec["ok"] = any(u.get("ok") for u in units)
    if errs:
        rec["error"] = "; ".join(errs)
    return rec


def scan_flight(path: str, digest: str, opts: dict, out: str, key: str, mapping=None, logbook: bool = True) -> dict:
    """First look at a log on a worker: read it; a log without a pack identity is replayed at once.

    Returns ``{"record": ...}`` for a log done here (its record.json written), or
    ``{"units": [...], "multi": bool}`` for the packs that join a logbook chain.
    """
    t_cpu = time.process_time()
    try:
        logs, multi = _read_packs(path, opts)
        infos = [_unit_info(log, path, digest, mapping) for log in logs]
        if logbook and any(u["pack_id"] for u in infos):
            return {"units": infos, "multi": multi, "cpu_s": time.process_time() - t_cpu}
        units = [_process(log, multi, path, digest, opts, out, mapping, None) for log in logs]
        rec = _record(path, digest, key, units)
    except Exception as e:  # noqa: BLE001 - unreadable: recorded, the batch goes on
        rec = _record(path, digest, key, [], one_line(e))
    rec["cpu_s"] = time.process_time() - t_cpu
    if rec["ok"]:
        write_record(out, rec)
    return {"record": rec}


def replay_unit(path: str, digest: str, instance, multi: bool, opts: dict, out: str, mapping, prev) -> dict:
    """One pack of one log in a logbook chain; ``prev`` is the previous flight's unit result, or a state, or None."""
    t_cpu = time.process_time()
    state = prev.get("health_out") if isinstance(prev, dict) and "health_in_digest" in prev else prev
    try:
        log = _read(path, opts, instance if multi else None)
        if multi:
            _drop_choice_note(log)
    except Exception as e:  # noqa: BLE001
        from .logbook import state_digest
        return {"instance": instance, "ok": False, "error": one_line(e), "health_in_digest": state_digest(state),
                "health_out": state, "cpu_s": time.process_time() - t_cpu}
    unit = _process(log, multi, path, digest, opts, out, mapping, state, logbook=True)
    unit["cpu_s"] = time.process_time() - t_cpu
    return unit


def scan_chunk(items, opts: dict, out: str, key: str, mapping=None, logbook: bool = True) -> list[dict]:
    """:func:`scan_flight` for each ``(path, digest)`` of ``items``: one Dask task for a few logs."""
    return [scan_flight(p, d, opts, out, key, mapping, logbook) for p, d in items]


def replay_units(items, opts: dict, out: str, mapping, prev, chained: bool = True) -> list[dict]:
    """:func:`replay_unit` for each ``(path, digest, instance, multi)`` of ``items``, in order.

    ``chained``: consecutive flights of one pack, each starting from the unit before it (the first
    from ``prev``: the units of the segment before, a state, or None); else each on its own.
    """
    if isinstance(prev, list):  # the segment before in the chain: its last unit
        prev = prev[-1] if prev else None
    units = []
    for path, digest, inst, multi in items:
        u = replay_unit(path, digest, inst, multi, opts, out, mapping, prev if chained else None)
        units.append(u)
        if chained:
            prev = u
    return units


def chunk_size(n_logs: int, n_workers: int) -> int:
    """Logs per task: up to :data:`CHUNK_MAX`, keeping at least 8 tasks per worker for the balance at the end."""
    return max(1, min(CHUNK_MAX, n_logs // (8 * max(n_workers, 1))))


def _chunks(items, k: int):
    buf = []
    for x in items:
        buf.append(x)
        if len(buf) == k:
            yield buf
            buf = []
    if buf:
        yield buf


def write_record(out, rec: dict) -> None:
    d = flight_dir(out, rec["sha256"])
    d.mkdir(parents=True, exist_ok=True)
    from .report import dumps
    _atomic_write(d / "record.json", dumps(rec) + "\n")


# ------------------------------------------------------------------ the cluster

def local_cluster(workers: int):
    """A LocalCluster of ``workers`` single-threaded processes on loopback only, no dashboard.

    The scheduler's small HTTP server (health and metrics routes, which distributed starts
    even without the dashboard) goes to a free port on 127.0.0.1 instead of 8787.
    """
    import logging

    import dask
    from distributed import LocalCluster
    # periodic work of every process, CPU taken from the replays for a dashboard that is off (the
    # nannies pass this config to the worker processes): the workers' statistical profiler samples
    # every thread's stack every 10 ms; the event-loop tick (20 ms), the system monitor (psutil,
    # 500 ms) and the memory monitor (100 ms) run less often (the memory limit still holds, checked
    # every second)
    with dask.config.set(CLUSTER_CONFIG):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address=None, silence_logs=logging.ERROR, preload=[__name__],
                            worker_dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})


#: the Dask settings of :func:`local_cluster`
CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                  "distributed.admin.system-monitor.interval": "5s",
                  "distributed.worker.memory.monitor-interval": "1s"}


def dask_setup(worker=None) -> None:
    """Preload hook (``dask worker --preload uav_prognosis.batch``): import the replay pipeline as the worker
    starts rather than in its first task."""
    from . import fleet, html_report, log_replay, logbook, logs, report  # noqa: F401


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class Bar:
    """A one-line progress bar on stderr (only used on a terminal)."""

    def __init__(self, n: int, stream=None, width=30):
        self.n, self.stream, self.width, self.k, self.bad = n, stream or sys.stderr, width, 0, 0

    def step(self, ok: bool) -> None:
        self.k += 1
        self.bad += not ok
        f = self.k / max(self.n, 1)
        fill = int(self.width * f)
        self.stream.write(f"\rbatch [{'#' * fill}{'.' * (self.width - fill)}] {self.k}/{self.n}"
                          f"{f' ({self.bad} failed)' if self.bad else ''}")
        self.stream.flush()

    def done(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


@dataclass
class BatchResult:
    flights: int = 0
    failed: list = field(default_factory=list)
    skipped: int = 0
    wall_s: float = 0.0
    records: list = field(default_factory=list)  # the records of the logs replayed in this run
    cpu_s: float = 0.0  # CPU time of the work per log, summed over the workers

    def summary(self) -> dict:
        return {"flights": self.flights, "failed": [{"path": f["path"], "error": f["error"]} for f in self.failed],
                "skipped": self.skipped, "wall_s": self.wall_s}


def _load_record(out, digest: str) -> dict | None:
    p = flight_dir(out, digest) / "record.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def run_batch(inputs, out, opts: dict | None = None, workers: int | None = None, scheduler: str | None = None,
              force: bool = False, progress: bool = False, client=None, packs=None,
              logbook: bool = True, chunk: int | None = None) -> BatchResult:
    """Replay every log of ``inputs`` into ``out``; see the module docstring.

    ``packs``: the user's pack mapping file (:func:`uav_prognosis.fleet.load_mapping`) for logs
    that do not name their pack.  ``logbook``: carry each pack's health state from flight to
    flight in time order (:mod:`uav_prognosis.logbook`); off, every flight starts as configured.
    ``chunk``: logs per task (default :func:`chunk_size`); the results do not depend on it.
    """
    from .fleet import load_mapping
    t_wall = time.perf_counter()
    opts = {k: None for k in REPLAY_OPTIONS} | dict(opts or {})
    out = pathlib.Path(out).resolve()
    mapping = load_mapping(packs)
    check_options(opts)
    paths = discover(inputs, exclude=out)
    if not paths:
        raise BatchError("no logs found in " + ", ".join(map(str, inputs)))
    key = options_key(opts | {"packs": packs, "logbook": logbook})
    res = BatchResult()
    done: dict[str, dict] = {}  # digest -> record of a log done before with these options
    out.mkdir(parents=True, exist_ok=True)
    reports = opts.get("reports", True)
    if reports:
        from .html_report import write_plotly_js
        write_plotly_js(out)  # the flight pages refer to it
    # hashed one by one as the tasks are submitted: the workers start on the first logs meanwhile
    todo = _to_do(paths, out, key, force, res, done)
    first = next(todo, None)
    redone: set[str] = set()
    if first is not None:  # a cluster only when there is work
        bar = Bar(0) if progress else None
        with _cluster(workers, scheduler, client) as cl:
            k = chunk or chunk_size(len(paths), _n_workers(cl))
            redone = _run(cl, itertools.chain([first], todo), k, done, res, opts, out, key, mapping, logbook, bar)
        if bar:
            bar.done()
    res.skipped += sum(1 for d in done if d not in redone)
    res.failed.sort(key=lambda r: r["path"])
    (out / "failed.json").write_text(json.dumps(res.summary()["failed"], indent=2) + "\n")
    write_outputs(out, reports)
    res.wall_s = time.perf_counter() - t_wall
    return res


def _to_do(paths, out, key, force, res, done):
    """The ``(path, digest)`` of the logs to replay; unreadable ones into ``res.failed``, those done
    before with these options into ``done``, a content seen twice counted as skipped."""
    seen_digest: set[str] = set()
    for p in paths:
        try:
            digest = content_hash(p)
        except OSError as e:
            res.failed.append({"path": str(p), "error": one_line(e), "ok": False})
            continue
        if digest in seen_digest:  # the same content twice in the inputs
            res.skipped += 1
            continue
        seen_digest.add(digest)
        old = None if force else _load_record(out, digest)
        if old is not None and old.get("ok") and old.get("options_key") == key:
            done[digest] = dict(old, path=str(p))
        else:
            yield str(p), digest


def _order_key(u: dict):
    # flights with UNIX time first in time order, then those on their own clock, then by path
    return (0 if u["epoch"] else 1, u["t_start"], u["path"], str(u["instance"]))


def _n_workers(client) -> int:
    try:
        return max(1, sum(client.nthreads().values()))  # every worker (scheduler_info lists only a few)
    except Exception:  # noqa: BLE001 - only sizes the chunks
        return 1


def _run(client, todo, k, done, res, opts, out, key, mapping, logbook, bar) -> set:
    """Phase 1: scan (and replay the logs without a pack); phase 2: the logbook chains per pack.

    A task takes up to ``k`` logs: a chain's consecutive flights, or logs scanned together; a scan
    chunk that fails as a whole (its worker died) is tried again one log per task.
    """
    from distributed import as_completed

    from .logbook import state_digest

    def finish(rec):
        res.records.append(rec)
        res.cpu_s += rec.get("cpu_s", 0.0)
        if rec["ok"]:
            res.flights += 1
        if rec.get("error"):
            res.failed.append(rec)

    chained: dict[str, dict] = {}  # digest -> {"path", "multi", "units": {instance: unit}}
    futs = {}

    def submit_scan(items):
        f = client.submit(scan_chunk, items, opts, str(out), key, mapping, logbook,
                          key=f"scan-{items[0][1][:16]}-{len(items)}-{key}", pure=False)
        futs[f] = items
        ac.add(f)

    ac = as_completed()
    for items in _chunks(todo, k):
        submit_scan(items)
    if bar:
        bar.n += sum(len(x) for x in futs.values())
    for f in ac:
        items = futs.pop(f)
        try:
            rs = f.result()
        except Exception as e:  # noqa: BLE001 - the worker died (out of memory, killed)
            if len(items) > 1:  # which log of them: each on its own
                for it in items:
                    submit_scan([it])
                continue
            rs = [{"record": _record(*items[0], key, [], one_line(e))}]
        finally:
            f.release()
        for (p, d), r in zip(items, rs):
            if "record" in r:
                if bar:
                    bar.step(r["record"]["ok"])
                finish(r["record"])
            else:
                res.cpu_s += r.get("cpu_s", 0.0)
                chained[d] = {"path": p, "multi": r["multi"], "new": True,
                              "units": {u["instance"]: u | {"path": p} for u in r["units"]}}
    if not logbook:
        return set()
    for d, rec in done.items():
        if any(u.get("pack_id") for u in rec.get("units", [])):
            chained[d] = {"path": rec["path"], "multi": len(rec["units"]) > 1, "new": False, "old": rec,
                          "units": {u["instance"]: dict(u, path=rec["path"]) for u in rec["units"]}}
    # the chains: every pack's flights in time order, each starting from the one before
    by_pack: dict[str, list] = {}
    alone = []  # instances without identity in a log with one: on their own
    for d, c in chained.items():
        for inst, u in c["units"].items():
            if u.get("pack_id"):
                by_pack.setdefault(u["pack_id"], []).append((d, inst, u))
            elif c["new"]:
                alone.append((d, inst))
    futs = {}

    def submit_units(seg, prev, chained_):
        items = [(chained[d]["path"], d, inst, chained[d]["multi"]) for d, inst in seg]
        f = client.submit(replay_units, items, opts, str(out), mapping, prev, chained_,
                          key=f"unit-{seg[0][0][:16]}-{seg[0][1]}-{len(seg)}-{key}", pure=False)
        futs[f] = seg
        return f

    for pack, lst in by_pack.items():
        lst.sort(key=lambda x: _order_key(x[2]))
        state, jobs = None, []
        for d, inst, u in lst:
            if not jobs and not chained[d]["new"] and u.get("ok") and u.get("health_in_digest") == state_digest(state):
                state = u.get("health_out")  # done before from this very state: skip
                continue
            jobs.append((d, inst))  # from here on every flight of the pack is redone, in chain order
        prev = state
        for seg in _chunks(jobs, k):  # consecutive flights per task, each segment after the one before
            prev = submit_units(seg, prev, True)
    for seg in _chunks(alone, k):
        submit_units(seg, None, False)
    if bar:
        bar.n += sum(len(x) for x in futs.values())
    pending = {}
    for seg in futs.values():
        for d, inst in seg:
            pending[d] = pending.get(d, 0) + 1
    redone = set(pending)
    for f in as_completed(list(futs)):
        seg = futs[f]
        try:
            us = f.result()
        except Exception as e:  # noqa: BLE001 - the worker died (out of memory, killed), or the one before
            us = [{"instance": inst, "ok": False, "health_in_digest": None, "health_out": None,
                   "error": one_line(e)} for _, inst in seg]
        finally:
            f.release()
        for (d, inst), u in zip(seg, us):
            c = chained[d]
            res.cpu_s += u.pop("cpu_s", 0.0)
            c["units"][inst] = u | {"path": c["path"]}
            if bar:
                bar.step(u.get("ok", False))
            pending[d] -= 1
            if pending[d] == 0:  # every unit of this log is back: its record
                units = [{k_: v for k_, v in x.items() if k_ != "path"} for _, x in sorted(
                    c["units"].items(), key=lambda kv: str(kv[0]))]
                rec = _record(c["path"], d, key, units)
                if rec["ok"]:
                    write_record(out, rec)
                finish(rec)
    _write_logbook(out, by_pack, chained)
    return redone


def _write_logbook(out, by_pack, chained) -> None:
    """``DIR/logbook/<pack>.json``: every pack's last health state (what a live flight can start from)."""
    from .logbook import pack_file_name, write_state
    for pack, lst in by_pack.items():
        last = None
        for d, inst, _ in sorted(lst, key=lambda x: _order_key(chained[x[0]]["units"][x[1]])):
            u = chained[d]["units"][inst]
            if u.get("health_out"):
                last = u["health_out"]
        if last:
            write_state(pathlib.Path(out) / "logbook" / pack_file_name(pack), last)


def done_records(out) -> list[dict]:
    """The records of every flight done in ``out`` (this run and earlier ones)."""
    recs = []
    for p in sorted((pathlib.Path(out) / FLIGHTS_DIR).glob("*/record.json")):
        try:
            r = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if r.get("ok"):
            recs.append(r)
    return recs


def write_outputs(out, reports: bool = True) -> None:
    """The tables over every flight done in ``out``, and the fleet page ``fleet.html``."""
    from .fleet import write_tables
    flights, packs = write_tables(out, [u["row"] for r in done_records(out) for u in r.get("units", []) if u.get("ok")])
    if reports:
        from .html_report import PLOTLY_JS_NAME, fleet_page, write_plotly_js
        write_plotly_js(out)
        links = dict(zip(flights["sha256"], flights["report"])) if "report" in flights else {}
        _atomic_write(pathlib.Path(out) / "fleet.html", fleet_page(flights, packs, js=PLOTLY_JS_NAME, links=links))


class _cluster:
    """The client to use: the given one, a running scheduler's, or a LocalCluster made (and closed) here."""

    def __init__(self, workers, scheduler, client):
        self.workers, self.scheduler, self.client = workers, scheduler, client
        self.own_cluster = self.own_client = None

    def __enter__(self):
        from distributed import Client
        if self.client is not None:
            return self.client
        if self.scheduler:
            try:
                self.own_client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as e:
                raise BatchError(f"--scheduler {self.scheduler}: cannot connect ({one_line(e)})") from None
        else:
            self.own_cluster = local_cluster(self.workers or default_workers())
            self.own_client = Client(self.own_cluster)
        return self.own_client

    def __exit__(self, *exc):
        if self.own_client is not None:
            self.own_client.close()
        if self.own_cluster is not None:
            self.own_cluster.close()
        return False
