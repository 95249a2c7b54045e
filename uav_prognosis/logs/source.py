"""Where a log comes from: a regular file, a directory (rosbag2), or a stream read once.

Pipes, FIFOs, ``/dev/stdin`` and ``-`` can be read only once, but format detection and
the readers need to look at the data more than once (the header, then the rows).  A
stream is therefore copied, in one pass and in bounded memory, to a temporary file that
the readers then use like any other file; nothing is lost and nothing is read twice
from the stream.  The copy stops with a clear :class:`LogError` when

- no writer opens the FIFO, or no byte arrives, within ``timeout_s`` (a FIFO nobody
  writes to would otherwise block forever);
- the stream exceeds ``max_bytes`` (a stream that never ends);

and a character device other than a pipe (``/dev/zero``, ``/dev/urandom``, a terminal)
is refused at once: it is not a log.
"""
from __future__ import annotations

import contextlib
import errno
import os
import pathlib
import select
import shutil
import stat
import sys
import tempfile

from .base import LogError

#: the largest stream copied to disk (bytes); a regular file has no such limit
MAX_STREAM_BYTES = int(os.environ.get("UAV_PROGNOSIS_MAX_STREAM_BYTES", 8 << 30))
#: seconds to wait for a FIFO writer, or between two chunks of a stream
STREAM_TIMEOUT_S = float(os.environ.get("UAV_PROGNOSIS_STREAM_TIMEOUT_S", 30.0))
_CHUNK = 1 << 20


def is_stdin(path) -> bool:
    return str(path) == "-"


def _kind(path: pathlib.Path) -> str:
    """'file', 'dir', 'stream' (pipe, FIFO, socket) or 'device'."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise LogError(f"{path}: no such file or directory") from None
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    m = st.st_mode
    if stat.S_ISREG(m):
        return "file"
    if stat.S_ISDIR(m):
        return "dir"
    if stat.S_ISFIFO(m) or stat.S_ISSOCK(m):
        return "stream"
    return "device"


def _open_stream_fd(path) -> tuple[int, bool]:
    """A non-blocking fd for the stream (and whether we own it)."""
    if is_stdin(path):
        fd = sys.stdin.fileno()
        if os.isatty(fd):
            raise LogError("-: standard input is a terminal, not a log; pipe a file into it")
        return fd, False
    # O_NONBLOCK: opening a FIFO for reading does not wait for a writer; select() below does
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    return fd, True


def _copy_stream(path, dst, timeout_s: float, max_bytes: int) -> int:
    fd, own = _open_stream_fd(path)
    was_blocking = os.get_blocking(fd)
    os.set_blocking(fd, False)
    total = 0
    saw_data = False
    try:
        while True:
            r, _, _ = select.select([fd], [], [], timeout_s)
            if not r:
                what = "no data arrived" if not saw_data else "the stream stalled"
                raise LogError(f"{path}: {what} for {timeout_s:g} s (a FIFO without a writer?); "
                               f"giving up")
            try:
                chunk = os.read(fd, _CHUNK)
            except BlockingIOError:
                continue
            except OSError as e:
                if e.errno == errno.EAGAIN:
                    continue
                raise LogError(f"{path}: {e.strerror or e}") from None
            if not chunk:
                # EOF. (On Linux a FIFO opened O_NONBLOCK that never had a writer is not
                # reported readable, so select() above waits for the writer, with the timeout.)
                return total
            saw_data = True
            total += len(chunk)
            if total > max_bytes:
                raise LogError(f"{path}: the stream is longer than {max_bytes / 2**30:g} GiB "
                               f"(UAV_PROGNOSIS_MAX_STREAM_BYTES); does it ever end?")
            dst.write(chunk)
    finally:
        if own:
            os.close(fd)
        else:
            os.set_blocking(fd, was_blocking)


@contextlib.contextmanager
def local_path(path, timeout_s: float | None = None, max_bytes: int | None = None):
    """Yield a path the readers can open as often as they like.

    A regular file or a directory is yielded as it is; a stream (``-``, a pipe, a FIFO)
    is copied once to a temporary file, removed on exit; a device is refused.
    """
    timeout_s = STREAM_TIMEOUT_S if timeout_s is None else timeout_s
    max_bytes = MAX_STREAM_BYTES if max_bytes is None else max_bytes
    if is_stdin(path):
        kind = "stream"
    else:
        path = pathlib.Path(path)
        kind = _kind(path)
    if kind in ("file", "dir"):
        yield pathlib.Path(path)
        return
    if kind == "device":
        raise LogError(f"{path}: a device, not a log file, a pipe or a rosbag2 directory")
    tmpdir = tempfile.mkdtemp(prefix="uav_prognosis_stream_")
    try:
        tmp = pathlib.Path(tmpdir) / "input"
        with open(tmp, "wb") as dst:
            n = _copy_stream(path, dst, timeout_s, max_bytes)
        if n == 0:
            raise LogError(f"{path}: the stream is empty")
        yield tmp
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def display_name(path) -> str:
    return "-" if is_stdin(path) else str(path)


__all__ = ["local_path", "display_name", "MAX_STREAM_BYTES", "STREAM_TIMEOUT_S"]
