"""Logging set-up for the long-running commands (``abstand api``, ``worker``, ``serve``): one format."""

from __future__ import annotations

import logging

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(level: int = logging.INFO) -> None:
    logging.basicConfig(level=level, format=FORMAT)


def stacks_on_signal() -> None:
    """``kill -USR2 <pid>`` then writes every thread's Python stack to the process's stderr (its log).

    faulthandler writes from the signal itself, so a process whose main thread is stuck in C code (a
    socket read, a lock, a compiled kernel) still says where it is. SIGUSR1 is taken: Celery's soft time
    limit in pool children, its own thread dump in the parent.
    """
    import faulthandler
    import signal
    import sys

    # the process's own stderr: in a Celery pool child ``sys.stderr`` is a logging proxy without a file
    # descriptor, and faulthandler writes to a descriptor (from the signal, without Python's help)
    stderr = sys.__stderr__
    if stderr is None:
        return
    try:
        faulthandler.register(signal.SIGUSR2, file=stderr, all_threads=True)
    except (AttributeError, OSError, ValueError) as exc:  # no usable descriptor: nothing to write to
        logging.getLogger("abstand").warning("no thread dumps on SIGUSR2: %s", exc)
