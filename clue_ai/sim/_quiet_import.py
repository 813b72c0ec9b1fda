"""pybullet without its banner: its C library prints its build time when imported.

This module is the package's first import, so no process that simulates (the CLI's, its
workers, the runner's) shows that line; file descriptors 1 and 2 (what C writes to) point at
/dev/null only while pybullet is imported, so later errors are seen as usual.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def _c_output_discarded() -> Iterator[None]:
    """C-level standard output and error go to /dev/null for the duration."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "w") as devnull:
            for fd in saved:
                os.dup2(devnull.fileno(), fd)
        yield
    finally:
        ctypes.CDLL(None).fflush(None)  # anything C buffered is written now, into /dev/null
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)


with _c_output_discarded():
    import pybullet  # noqa: F401  (imported here for its side effect: later imports find it loaded)
