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

The work per log is independent, so each is one task; results come back as small
dicts (the arrays stay on the worker, which writes the flight's files itself: the
workers must see ``DIR`` under the same path, true for a local cluster and for a
cluster on a shared filesystem).
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import pathlib
import sys
import time
from dataclasses import dataclass, field

#: file name endings of the formats replay reads (directory search); a rosbag2 directory is one log
LOG_SUFFIXES = (".ulg", ".bin", ".log", ".csv", ".db3", ".mcap")
#: options of ``replay`` that change a flight's result (the rerun key)
REPLAY_OPTIONS = ("format", "topic", "instance", "config", "capacity_ah", "cells", "chemistry", "battery",
                  "initial_soc", "svt_v_per_cell", "threshold_soc", "model", "power_profile")
FLIGHTS_DIR = "flights"


class BatchError(ValueError):
    """The batch as asked cannot run (no inputs, bad scheduler address); one line."""


# ------------------------------------------------------------------ inputs

def _is_bag_dir(p: pathlib.Path) -> bool:
    from .logs.rosbag import is_bag
    return p.is_dir() and is_bag(p)


def _walk(root: pathlib.Path, exclude: pathlib.Path | None):
    """Logs under a directory: rosbag2 directories whole, files by their ending."""
    for d, dirs, files in os.walk(root):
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


def _replay_pack(log, opts: dict):
    """(cfg, OfflineRun, summary) of one pack's log with replay's defaults and options."""
    from types import SimpleNamespace

    from .commands.replay import prepare, replay_log
    cfg, soc0, notes, src = prepare(log, SimpleNamespace(**opts))
    log.warnings.extend(notes)
    predictors = None
    if opts.get("model") or opts.get("power_profile"):
        from .core.model_predictor import PowerProfile, make_predictors
        prof = PowerProfile.from_csv(opts["power_profile"]) if opts.get("power_profile") else None
        predictors = make_predictors(cfg, None, bool(opts.get("model")), prof)
    run, s = replay_log(log, cfg, soc0, None, predictors)
    s["sources"] = src
    return cfg, run, s


def replay_flight(path: str, digest: str, opts: dict, out: str, key: str, mapping=None) -> dict:
    """Replay one log (every battery instance it has, unless ``instance`` is given) and write its files.

    Runs on a worker; returns the log's record: ``ok``, ``rows`` (one flights.parquet row per
    pack) or ``error`` (one line).  Never raises for a bad log: the batch goes on.
    """
    t_cpu = time.process_time()
    rec = {"path": str(path), "sha256": digest, "options_key": key}
    try:
        from .fleet import flight_row
        from .logs import read_log
        from .report import dumps, staged_output
        first = read_log(path, opts.get("format"), opts.get("topic"), opts.get("instance"))
        logs = [first]
        if opts.get("instance") is None:
            for inst in first.info.get("instances", [])[1:]:
                logs.append(read_log(path, opts.get("format"), opts.get("topic"), inst))
        multi = len(logs) > 1
        rows, done = [], []
        for log in logs:
            if multi:  # the note about the other instances is answered by replaying them all
                log.warnings[:] = [w for w in log.warnings if "(choose with --instance)" not in w]
            cfg, run, s = _replay_pack(log, opts)
            rows.append(flight_row(log, cfg, run, s, path=str(path), sha256=digest, mapping=mapping,
                                   health=run.health))
            done.append((log, s))
        rec.update(ok=True, rows=rows)
        rec["cpu_s"] = time.process_time() - t_cpu
        with staged_output(flight_dir(out, digest)) as d:
            for log, s in done:
                suffix = f"_i{log.info.get('instance')}" if multi else ""
                (d / f"summary{suffix}.json").write_text(dumps(s) + "\n")
            (d / "record.json").write_text(dumps(rec) + "\n")
    except Exception as e:  # noqa: BLE001 - one bad log must not stop the batch
        rec.update(ok=False, error=one_line(e))
        rec["cpu_s"] = time.process_time() - t_cpu
    return rec


# ------------------------------------------------------------------ the cluster

def local_cluster(workers: int):
    """A LocalCluster of ``workers`` single-threaded processes on loopback only, no dashboard.

    The scheduler's small HTTP server (health and metrics routes, which distributed starts
    even without the dashboard) goes to a free port on 127.0.0.1 instead of 8787.
    """
    import logging

    from distributed import LocalCluster
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, silence_logs=logging.ERROR,
                        worker_dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class Bar:
    """A one-line progress bar on stderr (only used on a terminal)."""

    def __init__(self, n: int, stream=sys.stderr, width=30):
        self.n, self.stream, self.width, self.k, self.bad = n, stream, width, 0, 0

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
    records: list = field(default_factory=list)  # every record of this run (ok and failed)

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
              force: bool = False, progress: bool = False, client=None, packs=None) -> BatchResult:
    """Replay every log of ``inputs`` into ``out``; see the module docstring.

    ``packs``: the user's pack mapping file (:func:`uav_prognosis.fleet.load_mapping`) for logs
    that do not name their pack.
    """
    from .fleet import load_mapping
    t_wall = time.perf_counter()
    opts = {k: None for k in REPLAY_OPTIONS} | dict(opts or {})
    out = pathlib.Path(out).resolve()
    mapping = load_mapping(packs)
    paths = discover(inputs, exclude=out)
    if not paths:
        raise BatchError("no logs found in " + ", ".join(map(str, inputs)))
    key = options_key(opts | {"packs": packs})
    res = BatchResult()
    todo: list[tuple[str, str]] = []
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
            res.skipped += 1
            continue
        todo.append((str(p), digest))
    out.mkdir(parents=True, exist_ok=True)
    if todo:
        bar = Bar(len(todo)) if progress else None
        for rec in _map(todo, opts, out, key, mapping, workers, scheduler, client, bar):
            res.records.append(rec)
            if rec["ok"]:
                res.flights += 1
            else:
                res.failed.append(rec)
        if bar:
            bar.done()
    res.failed.sort(key=lambda r: r["path"])
    (out / "failed.json").write_text(json.dumps(res.summary()["failed"], indent=2) + "\n")
    write_outputs(out)
    res.wall_s = time.perf_counter() - t_wall
    return res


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


def write_outputs(out) -> None:
    """The tables over every flight done in ``out``."""
    from .fleet import write_tables
    write_tables(out, [row for r in done_records(out) for row in r.get("rows", [])])


def _map(todo, opts, out, key, mapping, workers, scheduler, client, bar):
    """Yield the record of every log as it completes, on the cluster asked for."""
    from distributed import Client, as_completed
    own_cluster = own_client = None
    try:
        if client is None:
            if scheduler:
                try:
                    client = own_client = Client(scheduler, timeout="10s")
                except (OSError, TimeoutError, ValueError) as e:
                    raise BatchError(f"--scheduler {scheduler}: cannot connect ({one_line(e)})") from None
            else:
                own_cluster = local_cluster(workers or default_workers())
                client = own_client = Client(own_cluster)
        futs = {client.submit(replay_flight, p, d, opts, str(out), key, mapping, key=f"replay-{d[:16]}-{key}",
                              pure=False): (p, d) for p, d in todo}
        for f in as_completed(futs):
            try:
                rec = f.result()
            except Exception as e:  # noqa: BLE001 - the worker died (out of memory, killed)
                p, d = futs[f]
                rec = {"path": p, "sha256": d, "options_key": key, "ok": False, "error": one_line(e)}
            f.release()
            if bar:
                bar.step(rec["ok"])
            yield rec
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
