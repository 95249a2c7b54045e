"""``uav-prognosis``: one console script, one sub-command per module in ``uav_prognosis.commands``.

Each command module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed arguments and returning the exit status.
Errors the user can fix (bad parameters, unreadable files) are raised as
:class:`UserError` (or ``ParameterError``/``ValueError`` from the core) and become one
``error: ...`` line on stderr and exit status 2, never a traceback.

Ctrl-C is one ``interrupted`` line and exit status 130 from the first line of this module on:
it imports only the standard library's ``sys`` at load time and the rest (the commands, numpy,
...; about 0.2 s) inside :func:`main`'s ``try``, since the console script imports this module
before it calls ``main`` (a KeyboardInterrupt in a module-level import was a traceback).
"""
from __future__ import annotations

import sys


class UserError(Exception):
    """An error in what the user asked for; printed as one line, exit status 2."""


def build_parser():
    import importlib
    import pkgutil

    from . import argtypes, commands
    ap = argtypes.ArgumentParser(prog="uav-prognosis",
                                 description="Li-Po SoC estimation and flight-endurance prognosis for multirotor UAVs")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in sorted(m.name for m in pkgutil.iter_modules(commands.__path__)):
        if mod.startswith("_"):
            continue
        importlib.import_module(f"{commands.__name__}.{mod}").register(sub)
    return ap


def _load(got: list):
    """The imports (``ParameterError``, the parser and with it every command), with a Ctrl-C recorded in
    ``got`` as well as raised: an extension module's initialisation (numpy's) can turn the
    KeyboardInterrupt raised inside it into an ImportError of its own."""
    import signal
    import threading

    def _record(signum, frame):
        got.append(signum)
        raise KeyboardInterrupt
    own = (threading.current_thread() is threading.main_thread()
           and signal.getsignal(signal.SIGINT) is signal.default_int_handler)
    previous = signal.signal(signal.SIGINT, _record) if own else None
    try:
        from .core.params import ParameterError
        return ParameterError, build_parser()
    finally:
        if own:
            signal.signal(signal.SIGINT, previous)


def main(argv=None) -> int:
    got: list[int] = []
    ParameterError = UserError  # (until it is imported)
    try:
        try:
            ParameterError, ap = _load(got)
        except Exception:
            if not got:
                raise
            raise KeyboardInterrupt from None
        try:
            args = ap.parse_args(argv)
        except SystemExit as e:  # --help (0) or a bad argument (2, one error: line printed)
            return e.code if isinstance(e.code, int) else 2
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (UserError, ParameterError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    # `python -m uav_prognosis.cli`: run the imported module's main, so that the UserError
    # the commands raise (uav_prognosis.cli.UserError) is the one caught, not __main__.UserError
    from uav_prognosis.cli import main as _main
    sys.exit(_main())
