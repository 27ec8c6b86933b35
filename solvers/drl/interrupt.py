"""Ctrl-C during training: the loop finishes the episode it is in, saves there and raises `Interrupted`."""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path

__all__ = ["Interrupted", "deferred_interrupt"]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) stopped the run at the end of an episode, after saving its checkpoint there:
    the same job again resumes from `episode` as if it had never stopped."""

    def __init__(self, episode: int, out: str | Path):
        self.episode, self.out = int(episode), str(out)
        super().__init__(f"interrupted at episode {self.episode}; rerun the same command to resume")


@contextlib.contextmanager
def deferred_interrupt():
    """A list that a Ctrl-C (SIGINT) appends to instead of raising, so the loop finishes the episode it
    is in and saves; a second Ctrl-C raises KeyboardInterrupt at once (the last checkpoint is kept).
    Only in the main thread and over Python's default handler: anything else keeps its own."""
    asked: list[int] = []
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield asked
        return

    def handler(signum, frame):
        asked.append(signum)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    signal.signal(signal.SIGINT, handler)
    try:
        yield asked
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
