#!/usr/bin/env python3
"""Install Foxglove Studio 1.48's open-source core and React 17 into build/foxglove (``make foxglove``).

``@foxglove/studio-base`` 1.48.0 (MPL-2.0) ships Studio's web bundle (``assets/index.js``, React and
react-dom as externals); ``tools/foxglove/harness.html`` renders its ``App`` and
``test/test_foxglove_layout.py`` opens the repository's layouts in it in headless Chromium.  The
versions and their sha512 integrity are pinned by ``tools/foxglove/package-lock.json`` and installed
with ``npm ci`` (no install scripts run).  A finished install is kept (``build/foxglove/.lock-sha256``
names the lockfile it came from).  Without npm this says so and exits 0: the test then skips.  An install
that fails (no access to the registry) or is stopped (Ctrl-C) leaves nothing behind: its staging folder
``build/foxglove.partial-PID`` goes, and one left by a process that no longer runs (SIGKILL) is removed by
the next install; the failure is one line and npm's exit status.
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


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(dest: pathlib.Path = DEST) -> None:
    """The staging folders of installs whose process no longer runs (killed, the machine stopped)."""
    for p in dest.parent.glob(f"{dest.name}.partial-*"):
        pid = p.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _running(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def install(dest: pathlib.Path = DEST) -> pathlib.Path:
    """``dest`` with the pinned packages in ``dest/node_modules``; installed next to it, then renamed
    (a failed or interrupted install removes its staging folder)."""
    if installed(dest):
        return dest
    npm = shutil.which("npm")
    if npm is None:
        raise FileNotFoundError("npm not found")
    remove_stale(dest)
    tmp = dest.with_name(f"{dest.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
        for f in FILES:
            shutil.copy2(SPEC / f, tmp / f)
        subprocess.run([npm, "ci", "--ignore-scripts", "--no-audit", "--no-fund", "--loglevel=error"],
                       cwd=tmp, check=True)
        (tmp / ".lock-sha256").write_text(lock_digest() + "\n")
        if not installed(dest):  # (else another process -- a parallel test run -- finished first: keep its copy)
            shutil.rmtree(dest, ignore_errors=True)
            try:
                tmp.rename(dest)
            except OSError:
                if not installed(dest):  # (one finished between the two lines above)
                    raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv  # [DIR]: another place than build/foxglove
    try:
        d = install(pathlib.Path(args[0]).resolve() if args else DEST)
    except FileNotFoundError:
        print("install_foxglove: npm not found; test/test_foxglove_layout.py will skip", file=sys.stderr)
        return 0
    except subprocess.CalledProcessError as e:
        print(f"install_foxglove: npm ci failed (exit {e.returncode}; no access to the npm registry?): "
              f"nothing installed, test/test_foxglove_layout.py will fail", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("install_foxglove: interrupted: nothing installed", file=sys.stderr)
        return 130
    print(f"Foxglove Studio core (@foxglove/studio-base 1.48.0) in {d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
