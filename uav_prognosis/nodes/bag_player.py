"""``bag_player``: play a rosbag2 into the graph with ``/clock``, at a rate factor (``ros2 bag play`` stand-in).

Usage::

    bag_player BAG [--rate R] [--topics T ...] [--no-clock] [--clock-hz F] [--wait-for-subscribers S]
                   [--ros-args ...]

``ros2 bag play`` is not available without a full ROS install, so this node reads
the bag (sqlite3 or mcap) with the pure-Python ``rosbags`` package and publishes
each message's stored bytes unchanged (they are the CDR rclpy itself would send),
at the bag's receive times scaled by ``1 / rate``.  With the clock on (default)
it publishes ``rosgraph_msgs/Clock`` on ``/clock``: the bag time of the latest
message played, at every message and at ``--clock-hz`` in between, so nodes
started with ``use_sim_time:=true`` see the recording's time.  Sim time never runs
ahead of the data.

Topics keep their recorded names (relative names resolve in the player's
namespace, so ``--ros-args -r __ns:=/uav1`` plays into a vehicle's namespace);
a topic whose message type is not installed is skipped with a warning.  Publishers
are RELIABLE with a deep queue (``--queue-depth``), which best-effort subscribers
(the nodes' ``battery_state`` input) accept.

``--wait-for-subscribers S`` holds playback until every played topic has a
subscriber (at most S seconds): what tests and scripted runs want.
"""
from __future__ import annotations

import argparse
import importlib
import math
import sys
import time

import rclpy
from rclpy.exceptions import NameValidationException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from .. import argtypes
from ..core.params import ParameterError
from .base import RCLError, check_params_files, rcl_message

CLOCK_TOPIC = "/clock"


class BagError(ValueError):
    """The bag cannot be played; one clear line."""


def message_class(msgtype: str):
    """``pkg/msg/Name`` -> the installed rclpy message class, or None."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        return None
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        return None


class BagPlayerNode(Node):
    """Plays ``bag`` from a timer; ``done`` turns true after the last message (and its clock)."""

    def __init__(self, bag, rate: float = 1.0, topics=None, clock: bool = True, clock_hz: float = 50.0,
                 queue_depth: int = 1000, wait_for_subscribers_s: float = 0.0, max_burst: int = 20,
                 node_name: str = "bag_player", **kwargs):
        super().__init__(node_name, **kwargs)
        if not (math.isfinite(rate) and rate > 0):
            raise BagError(f"--rate = {rate!r}: must be a positive factor")
        if not (clock_hz > 0):
            raise BagError(f"--clock-hz = {clock_hz!r}: must be > 0")
        from rosbags.rosbag2 import Reader
        try:
            self._reader = Reader(bag)
            self._reader.open()
        except Exception as e:  # ReaderError, sqlite3/yaml errors, missing files
            raise BagError(f"{bag}: not a readable rosbag2 ({type(e).__name__}: "
                           f"{str(e).splitlines()[0][:160] if str(e) else ''})") from None
        want = None if not topics else {t.lstrip("/") for t in topics}
        conns, self.pubs = [], {}
        qos = QoSProfile(depth=queue_depth, reliability=ReliabilityPolicy.RELIABLE)
        for c in self._reader.connections:
            if want is not None and c.topic.lstrip("/") not in want:
                continue
            cls = message_class(c.msgtype)
            if cls is None:
                self.get_logger().warning(f"{c.topic}: message type {c.msgtype} is not installed; not played")
                continue
            if c.topic not in self.pubs:
                self.pubs[c.topic] = self.create_publisher(cls, c.topic, qos)
            conns.append(c)
        if not conns:
            found = ", ".join(sorted({c.topic for c in self._reader.connections})) or "none"
            self._reader.close()
            raise BagError(f"{bag}: nothing to play (topics asked: {sorted(want) if want else 'all'}; "
                           f"in the bag: {found})")
        self._messages = self._reader.messages(connections=conns)
        self._by_id = {id(c): c.topic for c in conns}
        self.rate = float(rate)
        self.max_burst = int(max_burst)
        self.clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock
            self._Clock = Clock
            self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, QoSProfile(depth=100))
        self.clock_period_s = 1.0 / clock_hz
        self.wait_s = float(wait_for_subscribers_s)
        self.played = 0
        self.total = sum(c.msgcount for c in conns)
        self.done = False
        self.bag_t0_ns: int | None = None
        self.clock_ns: int | None = None  # the bag time last published on /clock
        self._next = None  # (topic, t_ns, raw) not yet published
        self._wall0: float | None = None
        self._waiting_since = time.monotonic()
        self._last_clock_wall = -math.inf
        self._pull()
        self._timer = self.create_timer(0.002, self._tick)

    # ---------------------------------------------------------------- playback
    def _pull(self) -> None:
        try:
            c, t_ns, raw = next(self._messages)
            self._next = (c.topic, t_ns, bytes(raw))
            if self.bag_t0_ns is None:
                self.bag_t0_ns = t_ns
        except StopIteration:
            self._next = None
        except Exception as e:  # a damaged storage part-way: stop there, say so
            self.get_logger().error(f"bag damaged after {self.played} messages ({type(e).__name__}); stopping")
            self._next = None

    def _subscribers_ready(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def _publish_clock(self, t_ns: int) -> None:
        if self.clock_pub is None or t_ns is None:
            return
        m = self._Clock()
        m.clock.sec, m.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.clock_pub.publish(m)
        self.clock_ns = t_ns
        self._last_clock_wall = time.monotonic()

    def _tick(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        if self._wall0 is None:
            if self.wait_s > 0 and not self._subscribers_ready():
                if now - self._waiting_since < self.wait_s:
                    return
                self.get_logger().warning("not every topic has a subscriber; playing anyway")
            self._wall0 = now
            self._publish_clock(self.bag_t0_ns)
        burst = 0
        while self._next is not None and burst < self.max_burst:
            topic, t_ns, raw = self._next
            due = self._wall0 + (t_ns - self.bag_t0_ns) / 1e9 / self.rate
            if due > now:
                break
            if self.clock_ns is None or t_ns > self.clock_ns:
                self._publish_clock(t_ns)
            self.pubs[topic].publish(raw)
            self.played += 1
            burst += 1
            self._pull()
        if self._next is None:
            self.done = True
            self.get_logger().info(f"played {self.played} messages")
            return
        if now - self._last_clock_wall >= self.clock_period_s:
            # between messages: bag time advances with the wall clock, but never past the next message
            t_play = self.bag_t0_ns + int((now - self._wall0) * self.rate * 1e9)
            t = min(t_play, self._next[1] - 1)
            if self.clock_ns is None or t > self.clock_ns:
                self._publish_clock(t)

    def destroy_node(self):
        try:
            self._reader.close()
        except Exception:
            pass
        return super().destroy_node()


def build_parser() -> argparse.ArgumentParser:
    ap = argtypes.ArgumentParser(prog="bag_player", description=__doc__.splitlines()[0],
                                 epilog="ROS arguments go after --ros-args (e.g. -r __ns:=/uav1).")
    ap.add_argument("bag", help="rosbag2 directory (sqlite3 or mcap)")
    ap.add_argument("--rate", type=argtypes.number("--rate", 0, 1e4, lo_open=True), default=1.0,
                    help="playback speed factor (default 1)")
    ap.add_argument("--topics", nargs="+", metavar="T", type=argtypes.ros_topic,
                    help="play only these topics (default: all)")
    ap.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    ap.add_argument("--clock-hz", type=argtypes.number("--clock-hz", 0, 1000, lo_open=True, unit="Hz"), default=50.0,
                    help="/clock rate between messages (default 50, wall)")
    ap.add_argument("--queue-depth", type=argtypes.number("--queue-depth", 1, 100000, integer=True), default=1000,
                    help="publisher queue depth (default 1000)")
    ap.add_argument("--wait-for-subscribers", type=argtypes.number("--wait-for-subscribers", 0, 86400, unit="s"),
                    default=0.0, metavar="S",
                    help="wait up to S s until every topic has a subscriber (default: do not wait)")
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    user = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    a = build_parser().parse_args(user)
    try:
        check_params_files(argv)
        rclpy.init(args=[argv[0], *ros_args])
    except (ParameterError, RCLError) as e:  # a bad --ros-args
        print(f"error: bag_player: {rcl_message(e)}", file=sys.stderr)
        return 2
    node = ex = None
    try:
        node = BagPlayerNode(a.bag, a.rate, a.topics, not a.no_clock, a.clock_hz, a.queue_depth,
                             a.wait_for_subscribers)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        while rclpy.ok() and not node.done:
            ex.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (BagError, NameValidationException) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if ex is not None:  # else its __del__ runs after rclpy's shutdown: an InvalidHandle traceback at exit
            ex.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
