"""SIGTERM stops a study the way Ctrl-C does.

Batch systems, `timeout` and `kill` send SIGTERM, whose default action ends the process at once:
no checkpoint, and status.json left at 'running'. While a study runs, SIGTERM instead raises
`Terminated`, a KeyboardInterrupt, so the study's Ctrl-C path writes its checkpoint and status
'stopped', and the command exits with 143 (128 + SIGTERM) instead of Ctrl-C's 130.
"""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator


class Terminated(KeyboardInterrupt):
    """The run received SIGTERM."""

    signal_name = "SIGTERM"
    exit_code = 128 + signal.SIGTERM


def _raise_terminated(signum, frame):
    raise Terminated("stopped by SIGTERM")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises Terminated (Python handles signals in the main thread
    only, so elsewhere the block changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
