"""All-or-nothing outputs that survive signals: a staging place, one move into place on success.

* :func:`staged_dir` -- a report folder (``--out DIR``): everything is written into a staging
  folder beside ``DIR``; on success the staging folder *becomes* ``DIR`` in one step
  (``renameat2(RENAME_EXCHANGE)`` where the kernel has it, else two renames with the old folder
  aside for an instant), so ``DIR`` holds exactly the new run's files -- nothing of an earlier
  run is left beside them -- and a failed run leaves ``DIR`` as it was.  An existing ``DIR``
  that is not a report of this package (no marker file) is refused, never replaced.
* :func:`staged_path` -- a new file or directory that must not exist yet (a rosbag2 bag):
  written under a staging name, renamed into place on success.
* :func:`replace_file` -- a small text file (``fit --out``) replaced in one step, with the umask's mode.

SIGTERM and SIGINT while staging raise in the main thread (``KeyboardInterrupt`` /
``SystemExit(128 + signum)``), so the staging place is removed before the process ends; one
whose exception a finalizer swallowed still stops the commit (:func:`signals_raise`).
Staging places of processes that no longer exist (SIGKILL, power loss) are removed by the next
run writing to the same place.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import pathlib
import re
import shutil
import signal
import tempfile
import threading

MARKER = ".uav-prognosis-report"  # in every report folder: this package may replace it
_STAGE = re.compile(r"^\.(?P<name>.+)\.(staging|partial|old)-(?P<pid>\d+)-")


class OutputError(OSError):
    """An output place that cannot be used (the message says why)."""


@contextlib.contextmanager
def signals_raise():
    """While inside: SIGTERM raises SystemExit(143) and SIGINT KeyboardInterrupt (where Python's own
    handler is in place), so ``finally`` blocks run.  Yields the signals received: a handler that ran
    inside a finalizer (a weakref callback, ``__del__``) had its exception swallowed ("Exception
    ignored in ..."), so the staging code asks :func:`_stop_if_signalled` before it commits, and the
    ``with`` raises on its way out.  A no-op outside the main thread."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def _raise(signum, _frame):
        got.append(signum)
        _stop_if_signalled(got)
    old = {signal.SIGTERM: signal.signal(signal.SIGTERM, _raise)}
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # (not an ignored or custom SIGINT)
        old[signal.SIGINT] = signal.signal(signal.SIGINT, _raise)
    try:
        yield got
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)
    _stop_if_signalled(got)  # (only without an exception on the way out)


def _stop_if_signalled(got: list[int]) -> None:
    """Raise what the first signal in ``got`` stands for (KeyboardInterrupt, SystemExit(128 + signum))."""
    if got:
        if got[0] == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + got[0])


_HELD = (signal.SIGTERM, signal.SIGINT)


@contextlib.contextmanager
def _held():
    """SIGTERM and SIGINT held back while inside (a no-op outside the main thread): one that comes
    meanwhile is delivered on the way out, so it cannot fall between creating a staging place and
    the ``try`` that removes it, nor interrupt that removal."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _sweep(parent: pathlib.Path, name: str) -> None:
    """Remove staging places of ``name`` left by processes that are gone."""
    try:
        entries = list(parent.iterdir())
    except OSError:
        return
    for p in entries:
        m = _STAGE.match(p.name)
        if m and m["name"] == name and not _alive(int(m["pid"])):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    p.unlink()


def _exchange(a: pathlib.Path, b: pathlib.Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False if not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0


@contextlib.contextmanager
def staged_dir(out):
    """Yield a staging folder; on success it replaces ``out`` as a whole (see the module docstring)."""
    if out is None:
        with tempfile.TemporaryDirectory(prefix="uav-prognosis-") as d:
            yield pathlib.Path(d)
        return
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise OutputError(f"--out {out}: exists, is not empty and is not a uav-prognosis report; "
                          f"choose a new or empty folder (it would be replaced as a whole)")
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    _sweep(parent, out.name)
    with signals_raise() as got:
        stage = None
        try:
            with _held():
                stage = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-{os.getpid()}-", dir=parent))
            yield stage
            _stop_if_signalled(got)
            (stage / MARKER).write_text("written by uav-prognosis; the folder is replaced as a whole on reuse\n")
            target = parent / out.name
            if target.exists():
                if not _exchange(stage, target):  # no RENAME_EXCHANGE: old aside, new in, old gone
                    aside = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=parent))
                    os.rename(target, aside / "d")
                    os.rename(stage, target)
                    stage = aside
            else:
                os.rename(stage, target)
        finally:
            with _held():
                if stage is not None:
                    shutil.rmtree(stage, ignore_errors=True)  # after a swap: the previous report


@contextlib.contextmanager
def staged_path(path):
    """Yield a staging path for a new file or directory ``path`` (it must not exist); on success
    it is renamed to ``path``, on any failure or signal it is removed."""
    path = pathlib.Path(path)
    if path.exists():
        raise OutputError(f"{path}: exists; choose another name or remove it")
    parent = path.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    _sweep(parent, path.name)
    with signals_raise() as got:
        holder = None
        try:
            with _held():
                holder = pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.partial-{os.getpid()}-", dir=parent))
            yield holder / path.name
            _stop_if_signalled(got)
            if path.exists():
                raise OutputError(f"{path}: appeared while it was being written; the new one is discarded")
            os.rename(holder / path.name, parent / path.name)
        finally:
            with _held():
                if holder is not None:
                    shutil.rmtree(holder, ignore_errors=True)


def replace_file(path, text: str) -> None:
    """Write ``text`` to ``path`` in one step (a temporary file beside it renamed over it): a reader
    sees the old file or the new one, never half of it.  The new file gets the mode the umask gives
    (``tempfile``'s own 0600 would hide a parameter file from the vehicle's service user); on any
    failure or SIGTERM/SIGINT the temporary file is removed."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with signals_raise():
        tmp = None
        try:
            with _held():
                fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(fd, 0o666 & ~umask)
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, path)
            tmp = None
        finally:
            with _held():
                if tmp is not None:
                    with contextlib.suppress(OSError):
                        os.unlink(tmp)
