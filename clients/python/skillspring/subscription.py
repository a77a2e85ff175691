"""Publications on a zenoh key, decoded and queued for a reader: a reproducer's telemetry,
loop figures and effector poses (:class:`Subscription`), and the trainer's job progress."""

from __future__ import annotations

import queue
from typing import TYPE_CHECKING, Iterator

from . import wire
from .errors import NoReply

if TYPE_CHECKING:
    from .client import Client


class _Updates:
    """Decoded publications on a key, queued (oldest dropped when full) for a waiting reader."""

    def __init__(self, session, key: str, cls, convert=lambda m: m, callback=None, buffer: int = 1000):
        self.queue: queue.Queue = queue.Queue(maxsize=max(1, buffer))
        self.errors = 0
        self.cls, self.convert, self.callback = cls, convert, callback
        self.sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        # On zenoh's thread, where nobody can catch: a sample that does not decode or convert
        # (a hostile payload, or a bug in a conversion) is counted in `errors` and dropped, and
        # the next one is read, rather than a traceback printed per sample at telemetry rate.
        # The user's callback is outside: zenoh reports its exceptions and keeps delivering.
        try:
            value = self.convert(wire.decode(self.cls, str(sample.encoding), sample.payload.to_bytes()))
        except Exception:
            self.errors += 1
            return
        if value is None:  # the conversion's filter: not for this reader
            return
        if self.callback is not None:
            self.callback(value)
            return
        while True:
            try:
                self.queue.put_nowait(value)
                return
            except queue.Full:
                try:
                    self.queue.get_nowait()
                except queue.Empty:
                    pass

    def get(self, timeout: float):
        try:
            return self.queue.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def close(self) -> None:
        self.sub.undeclare()


class Subscription:
    """Publications of a reproducer as they arrive: an iterator (``for x in sub``), with
    ``get(timeout)`` and ``take(n, timeout)``; a context manager."""

    def __init__(self, client: Client, key: str, cls, convert, callback, buffer: int):
        self.key = key
        self.timeout = client.timeout
        self._endpoints = client.endpoints
        self._updates = _Updates(client.session, key, cls, convert, callback, buffer)

    def get(self, timeout: float | None = None):
        """The next one; NoReply if none arrives within ``timeout`` (the client's by default)."""
        timeout = self.timeout if timeout is None else timeout
        v = self._updates.get(timeout)
        if v is None:
            raise NoReply(self.key, timeout, self._endpoints)
        return v

    def take(self, n: int, timeout: float | None = None) -> list:
        """The next ``n``, each within ``timeout``."""
        return [self.get(timeout) for _ in range(n)]

    def __iter__(self) -> Iterator:
        return self

    def __next__(self):
        return self.get()

    def close(self) -> None:
        self._updates.close()

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
