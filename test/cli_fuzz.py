"""Fuzzing every ``uav-prognosis`` command's arguments and files (issue 12, item 8).

Shared by ``test/test_cli_fuzz.py`` (a moderate number of cases, in the suite) and
``bench/bench_fuzz.py`` (>= 10,000 cases, prints the counts).  The commands and their flags
are read from the real parser (``cli.build_parser``), so a new command or flag is fuzzed
without touching this file.  Each case runs ``cli.main(argv)`` in this process and must end in

* exit status 2 with exactly one line starting with ``error:`` on stderr, or
* exit status 0 (or 1 for a ``stack`` that stopped early, which says so) and no ``error:``
  line, with valid JSON on stdout when ``--json`` was given,

never an exception out of ``main`` (a traceback), never a hang (a case has ``CASE_TIMEOUT_S``).

Values come from pools per kind of argument: numbers at and beyond their ranges, NaN/inf,
junk text, ROS names, and files -- a small valid flight log, valid and broken YAML
configurations (generated from the parameter metadata: every field at a boundary, beyond it,
of the wrong type; unknown keys), empty/binary/directory/missing paths.  The valid files keep
every run short (a 60 s mission, a 300 s log).  ``--truth pybamm`` and commands that start a
ROS graph or a cluster (stack, demo, batch, fleet-stack) are only run with at least one invalid argument
(they would take seconds to minutes per case otherwise; their valid paths have their own tests).
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import os
import pathlib
import signal
import traceback
from dataclasses import dataclass, field

import yaml
from hypothesis import strategies as st

from uav_prognosis.cli import build_parser, main
from uav_prognosis.core.params import SECTIONS

CASE_TIMEOUT_S = 120.0
#: commands whose valid runs are expensive (ROS graph, Dask cluster): fuzzed with >= 1 bad argument
EXPENSIVE = {"stack", "demo", "batch", "fleet-stack"}
#: choices never drawn (each run takes minutes)
SLOW_CHOICES = {("--truth", "pybamm")}
#: config keys that set the length of a run: only short or invalid values are drawn
RUN_LENGTH_KEYS = {("mission", "max_time_s"), ("mission", "sample_rate_hz"), ("mission", "segment_s")}
FAST_MISSION = {"max_time_s": 60.0, "sample_rate_hz": 5.0}

NUMBERS = ["0", "-1", "1", "2", "0.5", "-0", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e-308", "3e9",
           "2147483648", "4.5", "12", "24", "25", "100", "1000", "1001", "0.0001", "1e-9", "7", "0x10",
           "1e", "abc", "", " ", "1,5", "--", "2.5", "3.65", "60"]
TEXTS = ["", " ", "x", "bad ns!", "uav1", "/uav1", "a//b", "1abc", "~/x", "__x", "a" * 300, "é", "-",
         "nominal", "nominal,aged", "aged,,", "bogus", "1,50", "0", "1,999", "time=t_s,voltage=voltage_v",
         "time=t_s,voltage=nope", "=,=", "tcp://127.0.0.1:1", "battery", "battery_state", "/battery_state"]
#: flags whose value is a file or folder to read
#: arguments that make a run of the flight log valid (the synthetic log states no capacity)
BASE_ARGS = {c: ["--capacity-ah", "11", "--cells", "4"] for c in ("replay", "fit", "convert", "batch")}
#: appended after the drawn flags (argparse checks every occurrence, the last one wins): evaluate's
#: worker pool (forkserver) would start its server and workers for every case
LAST_ARGS = {"evaluate": ["--jobs", "1"]}
READ_FLAGS = {"--config", "--data", "--power-profile", "--packs", "input", "inputs"}
#: flags whose value is something to write
WRITE_FLAGS = {"--out", "--ros-params", "--figure", "output"}


@dataclass
class Files:
    """The files the fuzz cases point at (made once in ``root``)."""
    root: pathlib.Path
    read: list[str] = field(default_factory=list)
    configs: list[str] = field(default_factory=list)
    flight_csv: str = ""
    fast_config: str = ""
    counter: int = 0

    def new_path(self) -> str:
        self.counter += 1
        return str(self.root / "new" / f"o{self.counter}")


def make_files(root: pathlib.Path) -> Files:
    from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv
    root.mkdir(parents=True, exist_ok=True)
    (root / "new").mkdir(exist_ok=True)
    f = Files(root)
    csv = root / "flight.csv"
    write_plain_csv(csv, synthetic_flight(300, 2, soc0=0.95, seed=1))
    f.flight_csv = str(csv)
    fast = root / "fast.yaml"
    fast.write_text(yaml.safe_dump({"mission": FAST_MISSION}))
    f.fast_config = str(fast)
    (root / "empty").write_text("")
    (root / "binary").write_bytes(bytes(range(256)) * 8)
    (root / "dir").mkdir(exist_ok=True)
    (root / "text.csv").write_text("t_s,voltage_v,current_a\n0,abc,1\n1,,\n")
    (root / "header_only.csv").write_text("t_s,voltage_v,current_a\n")
    (root / "nan.csv").write_text("t_s,voltage_v,current_a\n" + "".join(f"{k},nan,nan\n" for k in range(50)))
    (root / "profile.csv").write_text("t_s,power_w\n0,300\n600,350\n1200,300\n")
    (root / "bad_profile.csv").write_text("t_s,power_w\n0,-5\n0,nan\n")
    (root / "list.yaml").write_text("- 1\n- 2\n")
    (root / "broken.yaml").write_text("battery: [1, 2\n")
    (root / "unknown.yaml").write_text("batery:\n  capacity_ah: 5\n")
    (root / "packs.yaml").write_text("'*': {pack: P1}\n")
    with open(csv) as src:
        head = "".join(src.readlines()[:40])
    (root / "short.csv").write_text(head)
    f.read = [f.flight_csv, f.fast_config, str(root / "empty"), str(root / "binary"), str(root / "dir"),
              str(root / "missing.yaml"), str(root / "text.csv"), str(root / "header_only.csv"),
              str(root / "nan.csv"), str(root / "profile.csv"), str(root / "bad_profile.csv"),
              str(root / "list.yaml"), str(root / "broken.yaml"), str(root / "unknown.yaml"),
              str(root / "packs.yaml"), str(root / "short.csv"), "/dev/null", "-"]
    return f


# --------------------------------------------------------------------------- configurations
def _field_values(f: dataclasses.Field) -> st.SearchStrategy:
    md = f.metadata
    d = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    vals: list = [d, None, "x", True, [1.0], {"a": 1}, float("nan"), float("inf"), -1e308]
    if md.get("choices"):
        vals += list(md["choices"]) + ["bogus", 1]
    lo, hi = md.get("lo"), md.get("hi")
    for b in (lo, hi):
        if b is not None:
            vals += [b, b - 1e-9 * max(1.0, abs(b)), b + 1e-9 * max(1.0, abs(b)), b - 1, b + 1, b * 2]
    if isinstance(d, tuple):
        vals += [[], [1.0], list(d)[::-1], [0.0] * len(d), list(d) + [1.0], ["a", "b"], [float("nan")] * 3]
    return st.sampled_from(vals)


def _config_entry(sec: str, cls) -> st.SearchStrategy:
    fields = [f for f in dataclasses.fields(cls)]
    return st.sampled_from(fields).flatmap(lambda f: st.tuples(
        st.just(sec), st.just(f.name),
        st.sampled_from([0.0, -1.0, float("nan"), "x", 1e9]) if (sec, f.name) in RUN_LENGTH_KEYS
        else _field_values(f)))


def config_texts() -> st.SearchStrategy[str]:
    """YAML texts: the fast mission plus a few fields at/beyond their ranges, unknown keys, junk."""
    entry = st.one_of(*[_config_entry(s, c) for s, c in SECTIONS.items()],
                      st.tuples(st.sampled_from(["battery", "bogus", "truth"]), st.sampled_from(["capacty_ah", "x"]),
                                st.just(1.0)))

    def build(entries):
        d = {"mission": dict(FAST_MISSION)}
        for sec, key, val in entries:
            d.setdefault(sec, {})[key] = val
        return yaml.safe_dump(d, allow_unicode=True)
    junk = st.sampled_from(["", "- 1\n", "battery: 3\n", "battery:\n  cells: [\n", "\x00\x01", "a: b: c\n",
                            "mission: {sample_rate_hz: 0.0001}\n", "prognosis: {svt_v_per_cell: 4.5}\n"])
    return st.one_of(st.lists(entry, min_size=0, max_size=4).map(build), junk)


# --------------------------------------------------------------------------- argument vectors
@dataclass
class Arg:
    flag: str  # option string, or the dest of a positional
    kind: str  # "flag" (no value), "choice", "read", "write", "value"
    choices: tuple = ()
    positional: bool = False
    nargs: object = None
    required: bool = False


def command_args() -> dict[str, list[Arg]]:
    """Every command and its arguments, read from the parser."""
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    out: dict[str, list[Arg]] = {}
    for name, p in sub.choices.items():
        args = []
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            flag = a.option_strings[0] if a.option_strings else a.dest
            if a.nargs == 0:
                kind = "flag"
            elif a.choices:
                kind = "choice"
            elif flag in READ_FLAGS or a.dest in READ_FLAGS:
                kind = "read"
            elif flag in WRITE_FLAGS or a.dest in WRITE_FLAGS:
                kind = "write"
            else:
                kind = "value"
            args.append(Arg(flag, kind, tuple(a.choices or ()), not a.option_strings, a.nargs,
                            bool(a.required) or not a.option_strings))
        out[name] = args
    return out


def _value(draw, arg: Arg, files: Files) -> str:
    if arg.kind == "choice":
        vals = [c for c in arg.choices if (arg.flag, c) not in SLOW_CHOICES]
        return draw(st.sampled_from(vals + ["bogus", ""]))
    if arg.kind == "read":
        if arg.flag == "--config":
            pool = st.sampled_from(["fast", "gen", "gen", "path"])
        else:
            pool = st.sampled_from(["path", "path", "csv"])
        how = draw(pool)
        if how == "fast":
            return files.fast_config
        if how == "csv":
            return files.flight_csv
        if how == "gen":
            p = files.new_path() + ".yaml"
            pathlib.Path(p).write_text(draw(config_texts()))
            return p
        return draw(st.sampled_from(files.read))
    if arg.kind == "write":
        return draw(st.sampled_from([files.new_path(), files.new_path(), str(files.root / "dir"),
                                     files.flight_csv + ".copy", "/proc/x/y", files.new_path() + "/a/b"]))
    return draw(st.one_of(st.sampled_from(NUMBERS), st.sampled_from(TEXTS),
                          st.floats(allow_nan=True, allow_infinity=True).map(repr),
                          st.integers(-2**40, 2**40).map(str)))


@st.composite
def argv_cases(draw, files: Files, commands: list[str] | None = None) -> list[str]:
    """One argument vector for one command (its positionals, a few of its flags)."""
    table = command_args()
    name = draw(st.sampled_from(sorted(commands or table)))
    args = table[name]
    argv = [name]
    if name in BASE_ARGS and draw(st.booleans()):
        argv += BASE_ARGS[name]  # what a valid run needs (the flags drawn below may override it)
    pos = []
    for a in args:
        if a.positional:
            if draw(st.floats(0, 1)) < 0.05:
                continue  # a missing positional
            n = 1 if a.nargs in (None, 1) else draw(st.integers(1, 3))
            pos += [_value(draw, a, files) for _ in range(n)]
    opts = [a for a in args if not a.positional]
    chosen = draw(st.lists(st.sampled_from(opts), max_size=5, unique_by=lambda a: a.flag)) if opts else []
    has_config = any(a.flag == "--config" for a in chosen)
    if not has_config and any(a.flag == "--config" for a in opts) and draw(st.booleans()):
        chosen.append(next(a for a in opts if a.flag == "--config"))
    for a in chosen:
        if a.kind == "flag":
            argv.append(a.flag)
        else:
            argv += [a.flag, _value(draw, a, files)]
    if "--config" in {a.flag for a in opts} and "--config" not in argv:
        argv += ["--config", files.fast_config]  # keep the mission short
    if "--out" in {a.flag for a in opts} and "--out" in argv and "--no-figures" in {a.flag for a in opts}:
        if draw(st.floats(0, 1)) < 0.8:
            argv.append("--no-figures")  # figures cost seconds; a few cases still draw them
    argv += LAST_ARGS.get(name, [])
    if draw(st.floats(0, 1)) < 0.03:
        argv.append(draw(st.sampled_from(["--bogus", "-x", "--help"])))
    return argv + (["--"] if pos and any(p.startswith("-") and p != "-" for p in pos) else []) + pos


# --------------------------------------------------------------------------- running a case
@dataclass
class Outcome:
    argv: list[str]
    rc: int | None
    out: str
    err: str
    exc: str | None = None

    @property
    def kind(self) -> str:
        if self.exc:
            return "traceback"
        return {0: "ok", 1: "incomplete", 2: "error"}.get(self.rc, f"rc={self.rc}")


class _Timeout(BaseException):
    pass


def _alarm(signum, frame):
    raise _Timeout()


def run_case(argv: list[str], timeout_s: float = CASE_TIMEOUT_S) -> Outcome:
    out, err = io.StringIO(), io.StringIO()
    import sys
    stdin = open(os.devnull)  # '-' and /dev/stdin read an empty stream, never the terminal
    old_stdin = sys.stdin
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    rc, exc = None, None
    try:
        sys.stdin = stdin
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(argv)
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 2
    except _Timeout:
        exc = f"hang: no answer within {timeout_s:g} s"
    except BaseException:  # noqa: BLE001 -- a traceback is what we look for
        exc = traceback.format_exc()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        sys.stdin = old_stdin
        stdin.close()
    return Outcome(argv, rc, out.getvalue(), err.getvalue(), exc)


def problems(o: Outcome) -> list[str]:
    """What is wrong with an outcome ([] = a clean refusal or a correct result)."""
    if o.exc:
        return [o.exc]
    lines = o.err.splitlines()
    errors = [x for x in lines if x.startswith("error:")]
    bad = []
    if "Traceback (most recent call last)" in o.err:
        bad.append("a traceback on stderr")
    if o.rc == 2:
        if len(errors) != 1:
            bad.append(f"exit 2 with {len(errors)} 'error:' lines")
    elif o.rc in (0, 1) and not (o.rc == 1 and o.argv[0] != "stack"):
        if errors:
            bad.append(f"exit {o.rc} with an 'error:' line: {errors[0]}")
        if o.rc == 0 and "--json" in o.argv and "--help" not in o.argv and "-h" not in o.argv:
            try:
                json.loads(o.out)
            except ValueError:
                bad.append("--json: stdout is not JSON")
    else:
        bad.append(f"exit status {o.rc}")
    return bad


def refused_by_parser(argv: list[str]) -> bool:
    """True if argparse refuses ``argv`` (so even an expensive command ends at once)."""
    ap = build_parser()
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        try:
            ap.parse_args(argv)
        except SystemExit:
            return True
    return False


def config_is_invalid(argv: list[str]) -> bool:
    from uav_prognosis.core.params import ParameterError, load_config
    if "--config" not in argv:
        return False
    try:
        load_config(argv[argv.index("--config") + 1])
    except (ParameterError, IndexError, ValueError, OSError):
        return True
    return False


#: commands whose valid run with the default mission (an empty or mission-less --config) takes minutes
#: on a loaded machine (evaluate: 6 scenarios x 5 seeds of a 21-min flight; record-sim: its bag)
LONG_WITH_DEFAULT_MISSION = {"evaluate", "record-sim"}


def default_mission(argv: list[str]) -> bool:
    """True if the (last) --config is valid and leaves the mission at its default length."""
    from uav_prognosis.core.params import MissionParams, load_config
    if "--config" not in argv:
        return False
    k = len(argv) - 1 - argv[::-1].index("--config")
    try:
        cfg = load_config(argv[k + 1])
    except Exception:
        return False
    return cfg.mission.max_time_s >= MissionParams().max_time_s


def cheap(argv: list[str]) -> bool:
    """A case that ends quickly: a cheap command, or one refused before any graph starts."""
    if argv[0] in LONG_WITH_DEFAULT_MISSION and default_mission(argv) and not refused_by_parser(argv):
        return False  # a valid run of minutes (bench_fuzz's 120 s case timeout called it a hang)
    return argv[0] not in EXPENSIVE or refused_by_parser(argv) or config_is_invalid(argv)


def environment() -> None:
    """What every case needs: no figures on screen, DDS on loopback."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
