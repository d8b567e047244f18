"""A warning about a repeated event (a refused streamed target, a bad stream message) logged at a bounded rate."""

from __future__ import annotations

import logging
import math
import time


class RateLimitedLog:
    """Warn about a repeated event at most once per `period` seconds, with the count of those not logged."""

    def __init__(self, logger: logging.Logger, what: str, period: float = 5.0) -> None:
        self.logger, self.what, self.period = logger, what, period
        self._last = -math.inf
        self._silenced = 0

    def log(self, detail: str) -> None:
        now = time.monotonic()
        if now - self._last < self.period:
            self._silenced += 1
            return
        more = f" ({self._silenced} more since the last report)" if self._silenced else ""
        self.logger.warning("%s: %s%s", self.what, detail, more)
        self._last, self._silenced = now, 0
