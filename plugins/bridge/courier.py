"""A sender thread for the lockstep's small control messages, so that the event loop never calls Zenoh's ``put``
(which may block on a congested link)."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable


class Courier:
    """Sends ``(key, payload)`` pairs in order on one daemon thread."""

    def __init__(self, put: Callable[[str, bytes], None], on_error: Callable[[BaseException], None],
                 name: str = "bridge-courier") -> None:
        self._put, self._on_error = put, on_error
        self._queue: deque[tuple[str, bytes]] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def send(self, key: str, payload: bytes) -> None:
        with self._cond:
            self._queue.append((key, payload))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                key, payload = self._queue.popleft()
            try:
                self._put(key, payload)
            except Exception as e:  # a closed session at shutdown, most likely: say so, keep going
                self._on_error(e)

    def close(self, timeout: float = 1.0) -> None:
        """Send what is queued (at most ``timeout`` seconds), then stop."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout)
