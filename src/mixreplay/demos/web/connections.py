"""Connection limits of `mixreplay serve` that uvicorn has no setting for.

uvicorn bounds the size of a request head (`h11_max_incomplete_event_size`), idle
keep-alive connections (`timeout_keep_alive`) and concurrent connections
(`limit_concurrency`, answered with 503), but it waits forever for a request that
arrives one header line at a time, and a connection that never sends a byte is never
closed. `bounded_h11` makes uvicorn's own h11 protocol class also

- close a connection whose request (head and body) is not complete `request_timeout`
  seconds after its first byte, or after the connection opened; and
- close at once a new connection from a client address that already holds
  `per_address` connections (0: no such limit, e.g. behind a reverse proxy, where every
  connection comes from the proxy).

So slow clients hold a connection for `request_timeout` seconds at most, and one
address cannot fill `limit_concurrency` on its own.
"""

from __future__ import annotations

import asyncio
from collections import Counter

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

_INCOMPLETE = (h11.IDLE, h11.SEND_BODY)
"""The client's h11 states while its request is still arriving."""


def bounded_h11(request_timeout: float, per_address: int) -> type[H11Protocol]:
    """uvicorn's h11 protocol with a request timeout and a per-address connection limit
    (pass it as `uvicorn.Config(http=...)`)."""
    if not request_timeout > 0:
        raise ValueError(f"request_timeout: must be > 0, got {request_timeout}")
    if per_address < 0:
        raise ValueError(f"per_address: must be >= 0, got {per_address}")
    open_by_address: Counter[str] = Counter()  # one event loop: no lock needed

    class BoundedH11Protocol(H11Protocol):
        _request_timer: asyncio.TimerHandle | None = None
        _address: str | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            address = self.client[0] if self.client else None
            if per_address and address is not None:
                if open_by_address[address] >= per_address:
                    self.transport.close()
                    return
                open_by_address[address] += 1
                self._address = address
            self._arm()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            if self._address is not None:
                open_by_address[self._address] -= 1
                if open_by_address[self._address] <= 0:
                    del open_by_address[self._address]
                self._address = None
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            if self._request_timer is None and self.conn.their_state in _INCOMPLETE:
                self._arm()  # the first byte of the next request on this connection
            super().data_received(data)
            if self.conn.their_state not in _INCOMPLETE:
                self._disarm()  # the whole request is here; the app answers it

        def on_response_complete(self) -> None:
            self._disarm()  # idle until the next request: uvicorn's keep-alive timeout
            super().on_response_complete()

        def _arm(self) -> None:
            self._disarm()
            self._request_timer = self.loop.call_later(request_timeout, self._expire)

        def _disarm(self) -> None:
            if self._request_timer is not None:
                self._request_timer.cancel()
                self._request_timer = None

        def _expire(self) -> None:
            self._request_timer = None
            if not self.transport.is_closing() and self.conn.their_state in _INCOMPLETE:
                self.transport.close()

    return BoundedH11Protocol
