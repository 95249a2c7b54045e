"""``uav-prognosis layouts --namespace NS --out DIR``: the Foxglove and PlotJuggler layouts for a vehicle.

Writes ``DIR/foxglove_layout.json`` and ``DIR/plotjuggler_layout.xml``: those of ``config/`` (root
namespace) with every topic resolved under the namespace as the nodes' are (``namespace:=uav1``,
``-r __ns:=/uav1``) and ``/diagnostics`` unchanged (every vehicle's: told apart by hardware_id).
Each file is replaced in one step; both are made and their places checked before either is written.
"""
from __future__ import annotations

from .. import argtypes


def register(sub) -> None:
    p = sub.add_parser("layouts", help="Foxglove and PlotJuggler layouts for a vehicle namespace",
                       description=__doc__)
    p.add_argument("--namespace", type=argtypes.ros_namespace, default="", metavar="NS",
                   help="the vehicle's namespace, e.g. /uav1 (default: the root, as config/)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write the two layouts to")
    p.set_defaults(func=run)


def run(a) -> int:
    import pathlib

    from ..atomic import replace_file
    from ..cli import UserError
    from ..layouts import layouts
    out = pathlib.Path(a.out)
    if not a.out.strip():  # (an unset shell variable: the current folder would be written to)
        raise UserError("--out: an empty folder name")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {a.out}: not a folder")
    files = layouts(a.namespace)
    for name in files:  # (both checked before either is written: never one new layout beside an old one)
        if (out / name).is_dir():
            raise UserError(f"--out {a.out}: {name} there is a folder, not replaced")
    for name, text in files.items():
        replace_file(out / name, text)
    print(f"wrote {', '.join(files)} for {'/' + a.namespace if a.namespace else 'the root namespace'} to {a.out}")
    return 0
