"""Every write to viser from one thread: viser's own event loop.

Viser 1.1.1's message buffer wakes its senders with `asyncio.Event.set()` called directly from the writing thread
(`AsyncMessageBuffer.push`). From any thread but the event loop's, that iterates the event's waiter deque while the
loop appends to it: "RuntimeError: deque mutated during iteration" after `_value` is already True, so the waiting
sender is never woken and every later `set()` is a no-op. The page then freezes, still "Connected", until another
browser's sender happens to clear the event. Writing only from the loop's thread removes the race.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from collections.abc import Callable
from typing import TypeVar

import viser

T = TypeVar("T")

TIMEOUT = 10.0  # s: a frame or a notification that waits longer finds the loop stopped or stuck


class ViserLoop:
    """Runs callables on the event loop of one viser server and returns their results."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.loop: asyncio.AbstractEventLoop = server._event_loop  # viser has no public accessor for its loop

    def on_loop(self) -> bool:
        try:
            return asyncio.get_running_loop() is self.loop
        except RuntimeError:
            return False

    def submit(self, fn: Callable[[], T]) -> concurrent.futures.Future[T]:
        """`fn()` on the loop's thread, soon; its result or exception in the returned future."""
        future: concurrent.futures.Future[T] = concurrent.futures.Future()

        def call() -> None:
            try:
                future.set_result(fn())
            except BaseException as exc:  # handed to the caller, which logs or re-raises it
                future.set_exception(exc)

        self.loop.call_soon_threadsafe(call)
        return future

    def run(self, fn: Callable[[], T]) -> T:
        """`fn()` on the loop's thread (at once when already there); its exception is raised here."""
        if self.on_loop():
            return fn()
        return self.submit(fn).result(timeout=TIMEOUT)
