"""The node executables' entry points (setup.py ``console_scripts``): Ctrl-C while one loads.

``battery_estimator`` and the others spend their first ~0.7 s importing rclpy, numpy and the node; a
SIGINT then (``ros2 launch`` stopped at once, a quick Ctrl-C) raised KeyboardInterrupt inside those
imports: a traceback, or an extension's own ImportError ("PyCapsule_Import could not import module
datetime"), exit 1 or -2.  Here the imports run with a SIGINT handler that only records the signal, and
a recorded one ends the executable cleanly (exit 0, as a Ctrl-C of a running node) before the node
starts.  This module imports only the standard library at load.
"""
from __future__ import annotations

import importlib
import signal
import threading


def _run(module: str) -> int:
    got: list[int] = []
    own = (threading.current_thread() is threading.main_thread()
           and signal.getsignal(signal.SIGINT) is signal.default_int_handler)
    previous = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum)) if own else None
    try:
        main = importlib.import_module(module).main
    except Exception:
        if got:  # (an interrupted extension import may fail its own way)
            return 0
        raise
    finally:
        if own:
            signal.signal(signal.SIGINT, previous)
    if got:
        return 0
    return main()


def sim_propulsion() -> int:
    return _run("uav_prognosis.nodes.sim_propulsion")


def battery_estimator() -> int:
    return _run("uav_prognosis.nodes.battery_estimator")


def prognosis() -> int:
    return _run("uav_prognosis.nodes.prognosis")


def bag_player() -> int:
    return _run("uav_prognosis.nodes.bag_player")
