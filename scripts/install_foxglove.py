#!/usr/bin/env python3
"""Install Foxglove Studio 1.48's open-source core and React 17 into build/foxglove (``make foxglove``).

``@foxglove/studio-base`` 1.48.0 (MPL-2.0) ships Studio's web bundle (``assets/index.js``, React and
react-dom as externals); ``tools/foxglove/harness.html`` renders its ``App`` and
``test/test_foxglove_layout.py`` opens the repository's layouts in it in headless Chromium.  The
versions and their sha512 integrity are pinned by ``tools/foxglove/package-lock.json`` and installed
with ``npm ci`` (no install scripts run).  A finished install is kept (``build/foxglove/.lock-sha256``
names the lockfile it came from).  Without npm this says so and exits 0: the test then skips.
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
SPEC = REPO / "tools" / "foxglove"
DEST = REPO / "build" / "foxglove"
FILES = ("package.json", "package-lock.json")
BUNDLE = pathlib.Path("node_modules/@foxglove/studio-base/assets/index.js")


def lock_digest() -> str:
    return hashlib.sha256(b"".join((SPEC / f).read_bytes() for f in FILES)).hexdigest()


def installed(dest: pathlib.Path = DEST) -> bool:
    stamp = dest / ".lock-sha256"
    return stamp.is_file() and stamp.read_text().strip() == lock_digest() and (dest / BUNDLE).is_file()


def install(dest: pathlib.Path = DEST) -> pathlib.Path:
    """``dest`` with the pinned packages in ``dest/node_modules``; installed next to it, then renamed."""
    if installed(dest):
        return dest
    npm = shutil.which("npm")
    if npm is None:
        raise FileNotFoundError("npm not found")
    tmp = dest.with_name(f"{dest.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for f in FILES:
        shutil.copy2(SPEC / f, tmp / f)
    subprocess.run([npm, "ci", "--ignore-scripts", "--no-audit", "--no-fund", "--loglevel=error"],
                   cwd=tmp, check=True)
    (tmp / ".lock-sha256").write_text(lock_digest() + "\n")
    if installed(dest):  # another process (a parallel test run) finished first: keep its copy
        shutil.rmtree(tmp)
        return dest
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


def main() -> int:
    try:
        d = install()
    except FileNotFoundError:
        print("install_foxglove: npm not found; test/test_foxglove_layout.py will skip", file=sys.stderr)
        return 0
    print(f"Foxglove Studio core (@foxglove/studio-base 1.48.0) in {d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
