"""What one websocket client may make the server do: the size of a message and how many a second.

Every websocket (the page's, forwarded to viser, and `/api/stream`) is read by the server's event loop, which also
answers every other client: a client that sends faster or bigger than these bounds must cost it little and stall
no one. uvicorn refuses a frame over `MAX_FRAME` before reading it (`ws_max_size`); the routes check the rest.
"""

from __future__ import annotations

import time

MAX_FRAME = 1 << 20  # bytes of any websocket message: a larger frame closes the socket with 1009 unread
STREAM_MAX_MESSAGE = 4096  # bytes of a `/api/stream` message (a target is under 200): over it closes with 1009
# `/api/stream` messages applied per second (the loop steps towards at most one target per 1 kHz step); beyond
# this a message waits for the next turn, replaced by any newer one: the newest still wins, a flood is not parsed
STREAM_RATE, STREAM_BURST = 1000.0, 1000
# messages per second a page may send viser (its camera and controls send tens while dragged): beyond this
# sustained the page's socket closes with 1008 (viser's client reconnects), since dropping one could lose a click
PAGE_RATE, PAGE_BURST = 200.0, 2000
TOO_BIG, POLICY = 1009, 1008  # websocket close codes
SESSION_ENDED = 4410  # a visitor's stream closes with this when its session ends (the reason says why)


class TokenBucket:
    """`rate` events a second on average, `burst` at once: `take` says whether one may happen now."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self._tokens = self.burst
        self._at = time.monotonic()

    def _refill(self) -> None:
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate)
        self._at = now

    def take(self) -> bool:
        self._refill()
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def delay(self) -> float:
        """Seconds until `take` succeeds."""
        self._refill()
        return max(0.0, (1.0 - self._tokens) / self.rate)
