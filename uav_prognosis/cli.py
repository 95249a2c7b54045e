"""``uav-prognosis``: one console script, one sub-command per module in ``uav_prognosis.commands``.

Each command module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed arguments and returning the exit status.
Errors the user can fix (bad parameters, unreadable files) are raised as
:class:`UserError` (or ``ParameterError``/``ValueError`` from the core) and become one
``error: ...`` line on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import argtypes, commands
from .core.params import ParameterError


class UserError(Exception):
    """An error in what the user asked for; printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    ap = argtypes.ArgumentParser(prog="uav-prognosis",
                                 description="Li-Po SoC estimation and flight-endurance prognosis for multirotor UAVs")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in sorted(m.name for m in pkgutil.iter_modules(commands.__path__)):
        if mod.startswith("_"):
            continue
        importlib.import_module(f"{commands.__name__}.{mod}").register(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad argument (2, one error: line printed)
        return e.code if isinstance(e.code, int) else 2
    try:
        return int(args.func(args) or 0)
    except (UserError, ParameterError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    # `python -m uav_prognosis.cli`: run the imported module's main, so that the UserError
    # the commands raise (uav_prognosis.cli.UserError) is the one caught, not __main__.UserError
    from uav_prognosis.cli import main as _main
    sys.exit(_main())
