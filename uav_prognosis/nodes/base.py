"""What the three nodes share: parameter handling, throttled warnings, QoS, ``main()``."""
from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from collections import Counter, deque
from typing import Any, Callable

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.params import ParameterError, capacity_layer
from ..core.robust import StampDecision, StampGate
from .params import ParamSpec
from .specs import NodeInfo, all_parameter_names

RCLError = _rclpy.RCLError
CAP_AH, CAP_STD = "battery.capacity_ah", "battery.capacity_rel_std"
CAP_KEYS = (CAP_AH, "battery.soh", CAP_STD)  # (core/params.capacity_layer's, as parameter names)


def best_effort_qos(depth: int) -> QoSProfile:
    """Subscriber QoS that receives from both reliable and best-effort publishers."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def reliable_qos(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos(depth: int = 1) -> QoSProfile:
    """TRANSIENT_LOCAL: a late subscriber gets the last ``depth`` messages."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class ThrottledWarnings:
    """Say each kind of problem once, then at most every ``period_s`` with a count.

    rclpy's own ``throttle_duration_sec`` is keyed by call site; here every kind of
    bad input has its own key, so a flood of one kind never hides another.
    """

    def __init__(self, log: Callable[[str], Any], period_s: float = 10.0, clock=time.monotonic):
        self.log = log
        self.period_s = period_s
        self.clock = clock
        self.counts: Counter = Counter()
        self._last: dict[str, float] = {}
        self._since: Counter = Counter()

    def __call__(self, key: str, text: str) -> None:
        self.counts[key] += 1
        now = self.clock()
        last = self._last.get(key)
        if last is None:
            self._last[key] = now
            self.log(f"{text} (reported at most every {self.period_s:g} s)")
        elif now - last >= self.period_s:
            self._last[key] = now
            n = self._since.pop(key, 0)
            self.log(f"{text} ({n + 1} times in the last {now - last:.0f} s)")
        else:
            self._since[key] += 1

    def once(self, key: str, text: str) -> None:
        """Say it the first time only (an unset stamp: the fallback is the node clock)."""
        self.counts[key] += 1
        if self.counts[key] == 1:
            self.log(text)


EXECUTORS = ("single", "events")
#: the node executables' executor (``$UAV_PROGNOSIS_EXECUTOR`` overrides): bench/bench_nodes.py measures both
DEFAULT_EXECUTOR = "events"


def make_executor(kind: str = "single", context=None):
    """``single``: rclpy's SingleThreadedExecutor; ``events``: the EventsExecutor (rclpy.experimental)."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind != "single":
        raise ValueError(f"executor {kind!r}: one of {', '.join(EXECUTORS)}")
    return SingleThreadedExecutor(context=context)


def typed_outputs(mode: str):
    """The ``uav_prognosis_msgs`` classes for ``typed_outputs`` = auto / on / off (None: JSON only)."""
    if mode == "off":
        return None
    from .. import ros_conversions as conv
    types = conv.typed_types()
    if types is None and mode == "on":
        raise ValueError("typed_outputs = on but uav_prognosis_msgs is not importable: build it "
                         "(python scripts/build_msgs.py uav_prognosis_msgs) and add its install prefix")
    return types


class RateMonitor:
    """Rate and age of the last sample per input key, as diagnostic_updater's frequency status does.

    Receive times (a monotonic wall clock) of the last ``window_s``; the rate is the count over
    the span; the age is the time since the last one.
    """

    def __init__(self, window_s: float = 10.0):
        self.window_s = window_s
        self._t: dict[str, deque] = {}

    def tick(self, key, now_s: float) -> None:
        q = self._t.get(key)
        if q is None:
            q = self._t[key] = deque()
        q.append(now_s)
        while q and now_s - q[0] > self.window_s:
            q.popleft()

    def age_s(self, key, now_s: float) -> float | None:
        q = self._t.get(key)
        return now_s - q[-1] if q else None

    def rate_hz(self, key, now_s: float) -> float | None:
        q = self._t.get(key)
        if not q or len(q) < 2:
            return None
        span = max(now_s, q[-1]) - q[0]
        return (len(q) - 1) / span if span > 0 else None


#: parameters rclpy itself may be given (not the node's own): never "unknown"
ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")


class TimeBase:
    """The stamp gate both nodes share (:class:`uav_prognosis.core.robust.StampGate`) and what they say.

    Header stamps in (integer ns, None when unset), seconds on a continuous time base out.
    Unset stamps (0/0) from the start (a driver that never stamps) take the node clock; among
    set ones they are skipped, and only more than ``confirm`` in a row switch to the node
    clock -- itself a clock switch the gate re-anchors, so the node clock and the stamps are
    never mixed (issue 12: one unset stamp made the node publish an FE of 97,319,737 s).  Every decision that is not a plain
    sample is reported (throttled, one key per kind) and counted in :attr:`counts`.
    """

    #: warning keys (stable: tests and users grep them)
    KEYS = {"non_increasing_time": "stale_stamp", "restart": "time_jump", "time_jump_forward": "clock_switch"}
    #: decisions not worth a warning of their own (the jump that led to them was said)
    QUIET = ("clock_switch",)

    def __init__(self, topic: str, warn: ThrottledWarnings, back_s: float, forward_s: float, confirm: int):
        self.topic = topic
        self.warn = warn
        self.gate = StampGate(back_s, forward_s, confirm, restart_back=True)
        self.unset_run = 0
        self.node_clock = False

    def configure(self, back_s: float, forward_s: float, confirm: int) -> None:
        self.gate.configure(back_s, forward_s, confirm)

    @property
    def counts(self) -> dict:
        return {**self.gate.counts, "messages_missing_est": self.gate.missing}

    def plain(self, stamp_ns: int | None) -> float | None:
        """The time of a set stamp that is the plain next one (:meth:`StampGate.plain`); None: ask :meth:`admit`
        (nothing was changed)."""
        if stamp_ns is None:
            return None
        t = self.gate.plain(stamp_ns)
        if t is not None:
            self.unset_run = 0
            self.node_clock = False
        return t

    def admit(self, stamp_ns: int | None, now_ns: Callable[[], int]) -> StampDecision:
        if stamp_ns is None:
            self.unset_run += 1
            stamped_before = self.gate.last_ns is not None and not self.node_clock
            if stamped_before and self.unset_run <= self.gate.confirm:
                self.warn("unset_stamp", f"{self.topic}: header stamp not set (0/0) among set ones: skipped (after "
                                         f"{self.gate.confirm} in a row the node clock is used)")
                return self.gate.admit(None)
            self.node_clock = True
            self.warn.once("unset_stamp", f"{self.topic}: header stamps not set; using the node clock (said once)")
            stamp_ns = now_ns()
        else:
            self.unset_run = 0
            self.node_clock = False
        d = self.gate.admit(stamp_ns)
        if d.reason and d.reason not in self.QUIET:
            self.warn(self.KEYS.get(d.reason, d.reason), f"{self.topic}: {d.text}")
        return d


class AdapterNode(Node):
    """A Node whose parameters come from :mod:`specs`; a change is applied or refused with a reason.

    Every value -- from ``--params-file``/``-p`` at start-up or a SetParameters call at run time
    -- is checked by the core's validator (``ParamSpec.check``: the same metadata, ranges and
    messages as ``--config`` and the CLI flags) before rclpy's descriptor checks see it, then
    the subclass's ``_configure(values, changed)`` builds what the values define (raising
    ParameterError/ValueError refuses the change, with the cross-field checks of the core
    Config).  A name no node of the package has is an error at start-up (a typo); a name of
    another of the package's nodes (a shared ``/**`` file) is ignored with a warning.

    The base constructor only declares and checks: a subclass calls :meth:`start_parameters`
    in its own ``__init__`` once its attributes exist (never from here, so ``_configure``
    never runs on a half-built object).
    """

    INFO: NodeInfo
    #: parameters refused at run time, with the reason ({ns}: the node's namespace, '' at the root): ones the
    #: node declares (a shared /** file sets them) but whose value in the graph is another node's
    RUN_TIME_REFUSED: dict[str, str] = {}

    def __init__(self, **kwargs):
        super().__init__(self.INFO.name, **kwargs)
        self.specs: dict[str, ParamSpec] = {s.name: s for s in self.INFO.specs()}
        self._check_overrides()
        for s in self.specs.values():
            self.declare_parameter(s.name, s.default, s.descriptor())
        self.warn = ThrottledWarnings(self.get_logger().warning)
        self._refused: dict[str, str] = {}
        self._derived = ""  # what _pre_set_parameters added to a request, and why (for the log line)
        self.add_pre_set_parameters_callback(self._pre_set_parameters)

    def callback_failed(self, what: str, e: Exception) -> None:
        """A callback's boundary: warn (throttled), unless the node is stopping -- after Ctrl-C a callback
        still under way finds its publishers' context shut down, which is no failure to report."""
        if self.context.ok():
            self.warn("internal", f"{what} callback failed: {e!r}")

    def _check_overrides(self) -> None:
        """Start-up values: refuse unknown names and bad values with the core's messages."""
        others = all_parameter_names()
        for name, p in list(self._parameter_overrides.items()):
            spec = self.specs.get(name)
            if spec is None:
                if name in ROS_OWN_PARAMETERS or name.startswith("qos_overrides."):
                    continue
                if name in others:
                    self.get_logger().warning(f"parameter {name} is not one of {self.INFO.name}'s: ignored")
                    continue
                raise ParameterError(f"{name}: unknown parameter of {self.INFO.name} "
                                     f"(see {self.INFO.name} --help or config/{self.INFO.name}.yaml)")
            value = spec.check(_plain(p.value))
            self._parameter_overrides[name] = Parameter(name, value=_ros_value(value, spec.kind))
        if _START_ARGV is not None and self._capacity_std_is_own():
            self._capacity_std_at_start(start_layers(_START_ARGV, self.get_fully_qualified_name()))

    def _capacity_std_is_own(self) -> bool:
        return {CAP_AH, CAP_STD} <= set(self.specs) and CAP_STD not in self.RUN_TIME_REFUSED

    def _capacity_std_at_start(self, layers: list[dict]) -> None:
        """The parameter files and ``-p`` in their order are layers, one over the last (as rcl merges
        them): ``capacity_layer``'s rule across them, e.g. ``-p battery.capacity_ah:=5.0`` after a
        ``fit`` file's capacity and its 0.03 puts the label-only default back."""
        now = {k.removeprefix("battery."): self.specs[k].default for k in CAP_KEYS if k in self.specs}
        for layer in layers:
            changes = {k.removeprefix("battery."): v for k, v in layer.items() if k in CAP_KEYS}
            changes.update(capacity_layer(changes, now))
            now.update(changes)
        std = now["capacity_rel_std"]
        given = self._parameter_overrides.get(CAP_STD)
        if given is not None and given.value != std:
            self.get_logger().info(f"{CAP_STD} = {std:g} (a capacity that is only the label), not {given.value:g}: "
                                   f"{CAP_AH} or battery.soh was given again after it, without it")
            self._parameter_overrides[CAP_STD] = Parameter(CAP_STD, value=float(std))

    def _pre_set_parameters(self, params: list) -> list:
        """Run time: check each value with the core's validator before rclpy's descriptor checks
        (whose messages differ). A refused value is replaced by the current one and the refusal
        remembered, so the change fails in :meth:`_on_set_parameters` with the core's message
        and nothing is applied (rclpy calls this once per set request)."""
        self._refused = {}
        out = []
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:
                out.append(p)
                continue
            if p.name in self.RUN_TIME_REFUSED:
                self._refused[p.name] = self.RUN_TIME_REFUSED[p.name].format(ns=self.get_namespace().rstrip("/"))
                out.append(self.get_parameter(p.name))
                continue
            try:
                out.append(Parameter(p.name, value=_ros_value(spec.check(_plain(p.value)), spec.kind)))
            except ParameterError as e:
                self._refused[p.name] = str(e)
                out.append(self.get_parameter(p.name))
        self._derived = ""
        if self._capacity_std_is_own() and not self._refused:  # the request is one layer
            changes = {p.name.removeprefix("battery."): p.value for p in out if p.name in CAP_KEYS}
            now = {k.removeprefix("battery."): self.get_parameter(k).value for k in CAP_KEYS if k in self.specs}
            reset = capacity_layer(changes, now)
            if reset:
                out.append(Parameter(CAP_STD, value=float(reset["capacity_rel_std"])))
                self._derived = f" ({CAP_STD}: the label-only default, for a capacity set without it)"
        return out

    def start_parameters(self) -> None:
        """Apply the start-up values (``_configure`` with every name) and accept changes from now on."""
        values = self.param_values()
        self._configure(values, set(values))
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def param_values(self) -> dict[str, Any]:
        out = {}
        for name in self.specs:
            v = self.get_parameter(name).value
            if type(v).__name__ == "array" or isinstance(v, tuple):
                v = list(v)
            out[name] = v
        return out

    def _on_set_parameters(self, params) -> SetParametersResult:
        refused, self._refused = self._refused, {}
        if refused:
            reason = "; ".join(refused.values())
            self.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        changed = {p.name: p.value for p in params if p.name in self.specs}
        if not changed:
            return SetParametersResult(successful=True)
        values = self.param_values()
        for k, v in changed.items():
            values[k] = list(v) if type(v).__name__ == "array" or isinstance(v, tuple) else v
        try:
            self._configure(values, set(changed))
        except (ParameterError, ValueError) as e:
            self.get_logger().warning(f"parameter change refused: {e}")
            return SetParametersResult(successful=False, reason=str(e))
        self.get_logger().info("parameters applied: " + ", ".join(f"{k}={values[k]!r}" for k in changed)
                               + self._derived)
        return SetParametersResult(successful=True)

    def _configure(self, values: dict[str, Any], changed: set[str]) -> None:
        raise NotImplementedError

    #: messages the middleware reports lost on this node's subscriptions (rclpy's message-lost event)
    lost = 0

    def lost_events(self) -> dict:
        """``event_callbacks`` for create_subscription counting message-lost events (where the RMW
        reports them; a KEEP_LAST queue that overflows locally is not reported by Fast DDS: the
        stamp gate estimates those from gaps in the stamps, ``stamps_messages_missing_est``)."""
        try:
            from rclpy.event_handler import SubscriptionEventCallbacks
        except ImportError:  # pragma: no cover - older rclpy
            return {}
        return {"event_callbacks": SubscriptionEventCallbacks(message_lost=self._on_message_lost)}

    def _on_message_lost(self, info) -> None:
        n = int(getattr(info, "total_count_change", 0) or 0)
        self.lost += n
        self.warn("message_lost", f"the middleware lost {n} message(s) on an input ({self.lost} in all)")

    def now_ns(self) -> int:
        """The node clock (sim time under use_sim_time): the fallback for unset stamps."""
        return self.get_clock().now().nanoseconds


def _plain(v):
    """A parameter value as plain Python (rclpy gives arrays as array.array)."""
    return list(v) if type(v).__name__ == "array" or isinstance(v, tuple) else v


def _ros_value(v, kind: str):
    """The validated value in the parameter's ROS type (an integer given for a double is a double,
    as in a YAML --config)."""
    if kind == "double":
        return float(v)
    if kind == "double_array":
        return [float(x) for x in v]
    if kind == "integer_array":
        return [int(x) for x in v]
    return v


def check_params_files(argv: list[str]) -> None:
    """Every ``--params-file FILE`` after ``--ros-args`` must be a readable YAML mapping (rcl's own
    messages for these are a traceback); the names and values in it are checked by the node."""
    args = argv[argv.index("--ros-args") + 1:] if "--ros-args" in argv else []
    for k, a in enumerate(args):
        if a != "--params-file":
            continue
        if k + 1 >= len(args):
            raise ParameterError("--params-file: expected a file name")
        f = args[k + 1]
        try:
            with open(f, encoding="utf-8") as fh:
                text = fh.read()
        except (OSError, UnicodeDecodeError) as e:
            raise ParameterError(f"--params-file {f}: {getattr(e, 'strerror', None) or e}") from None
        import yaml
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ParameterError(f"--params-file {f}: not valid YAML: {str(e).splitlines()[0]}") from None
        if not isinstance(data, dict) or not all(
                isinstance(v, dict) and isinstance(v.get("ros__parameters"), dict) for v in data.values()):
            raise ParameterError(f"--params-file {f}: expected a mapping NODE_NAME (or /**): "
                                 "{ros__parameters: {NAME: VALUE, ...}}")


def _matches(key: str, fqn: str) -> bool:
    """A parameter file's node key (``/**``, ``/**/prognosis``, ``/uav1/*``, ``prognosis``) against a node's
    fully qualified name, as rcl matches them (``**``: any tokens, ``*``: one)."""
    pattern = "".join("(?:/[^/]+)*" if t == "**" else "/[^/]+" if t == "*" else "/" + re.escape(t)
                      for t in key.strip("/").split("/"))
    return re.fullmatch(pattern, fqn) is not None


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def start_layers(argv: list[str], fqn: str) -> list[dict]:
    """The start-up parameter layers of the node ``fqn`` in their order: each ``--params-file`` (its
    entries for this node) and each run of ``-p NAME:=VALUE``, as rcl applies them one over the last."""
    import yaml
    args = argv[argv.index("--ros-args") + 1:] if "--ros-args" in argv else []
    layers: list[dict] = []
    flags: dict | None = None
    for k, a in enumerate(args[:-1]):
        if a == "--params-file":
            flags = None
            try:
                with open(args[k + 1], encoding="utf-8") as fh:
                    data = yaml.safe_load(fh) or {}
            except (OSError, UnicodeDecodeError, yaml.YAMLError):
                continue  # (check_params_files reported it)
            layer = {}
            for key, entry in data.items() if isinstance(data, dict) else ():
                if isinstance(key, str) and isinstance(entry, dict) and isinstance(entry.get("ros__parameters"), dict) \
                        and _matches(key, fqn):
                    layer.update(_flat(entry["ros__parameters"]))
            layers.append(layer)
        elif a in ("-p", "--param") and ":=" in args[k + 1]:
            name, _, text = args[k + 1].partition(":=")
            if flags is None:
                flags = {}
                layers.append(flags)
            try:
                flags[name] = yaml.safe_load(text)
            except yaml.YAMLError:
                flags[name] = text
        elif a.startswith("-") and a not in ("-p", "--param"):
            flags = None
    return layers


def rcl_message(e: Exception) -> str:
    """One line of an rcl error (they carry the C source locations after a comma)."""
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    msg = msg.removeprefix("failed to initialize rcl: ")
    return msg.split(", at /")[0]


def _wants_help(argv: list[str]) -> bool:
    user = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    return "-h" in user or "--help" in user


def run_node(cls, argv: list[str] | None = None) -> int:
    """``main()`` of a node executable: init, spin a SingleThreadedExecutor, shut down cleanly."""
    in_process = argv is not None  # (tests): the caller's SIGINT handler comes back afterwards
    argv = list(sys.argv if argv is None else argv)
    if _wants_help(argv):
        print(cls.INFO.help_text())
        return 0
    previous = _quiet_sigint()
    try:
        return _run_node(cls, argv)
    finally:
        # an executable ignores SIGINT from here to its exit: a second Ctrl-C (the terminal's to the
        # process group and the one ros2 launch passes on) would otherwise kill it while it stops
        # (exit -2; Python's finalisation puts back the default handler, not an ignored signal)
        if previous is not None:
            signal.signal(signal.SIGINT, previous if in_process else signal.SIG_IGN)


def _quiet_sigint():
    """Ctrl-C (and ``ros2 launch``'s SIGINT) must not raise KeyboardInterrupt in a node executable.

    rclpy's handler, installed by ``rclpy.init`` over Python's, shuts the context down and then
    calls Python's; Python's default raises KeyboardInterrupt at the next call into Python, which
    under the EventsExecutor is often a call from rclpy's C++ (a QoS event handler's ``__exit__``):
    the exception cannot pass there and the process aborts ("terminate called after throwing an
    instance of 'pybind11::error_already_set'", exit -6, no ``destroy_node``).  With this handler
    the spin loop ends because the context is shut down.  Returns the handler to restore."""
    _STOP.clear()
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGINT, lambda signum, frame: _STOP.set())


#: set by a SIGINT (also one before rclpy.init, which rclpy's handler does not see yet)
_STOP = threading.Event()
#: the executable's command line (its parameter layers, :func:`start_layers`); None in-process (a graph)
_START_ARGV: list[str] | None = None


def _run_node(cls, argv: list[str]) -> int:
    global _START_ARGV
    _START_ARGV = argv
    try:
        return _run_node_args(cls, argv)
    finally:
        _START_ARGV = None  # (a node made in this process later, e.g. by a test, has its own parameters)


def _run_node_args(cls, argv: list[str]) -> int:
    try:
        check_params_files(argv)
        rclpy.init(args=argv)
    except (ParameterError, RCLError) as e:  # an unreadable --params-file, a bad --ros-args
        print(f"error: {cls.INFO.name}: {rcl_message(e)}", file=sys.stderr)
        return 2
    node = None
    try:
        if _STOP.is_set():
            return 0
        node = cls()
        kind = os.environ.get("UAV_PROGNOSIS_EXECUTOR", DEFAULT_EXECUTOR)
        ex = make_executor(kind)
        ex.add_node(node)
        if kind == "events":
            # its spin() does not return when SIGINT shuts the context down: spin in slices
            while rclpy.ok() and not _STOP.is_set():
                ex.spin_once(timeout_sec=0.2)
        else:
            ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # SIGINT shuts the context down from the signal handler; a wait in progress can then
        # fail inside rclpy's C++ layer ("Unable to convert call argument"): a clean stop too
        if rclpy.ok():
            raise
    except (ParameterError, ValueError, ParameterException, NameValidationException) as e:
        # a bad value given at start-up, or a bad name (namespace, remapping)
        print(f"error: {cls.INFO.name}: {e}", file=sys.stderr)
        return 2
    finally:
        try:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
        except KeyboardInterrupt:  # a second Ctrl-C (or launch's SIGINT after ours) while shutting down
            pass
    return 0
