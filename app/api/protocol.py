"""HTTP/1.1 connections with read deadlines: a slow or silent client cannot hold one forever.

uvicorn's h11 protocol closes idle keep-alive connections but waits without limit for a
request's headers and body. ``DeadlineH11Protocol`` gives each request VPR_READ_TIMEOUT_S for
its headers (from its first byte, or from the connection's opening) and again as much for its
body (from the end of the headers). At a deadline the connection answers 408 when no answer
has started yet, and is closed; a request the app is still reading sees a disconnect, marked
``scope["vpr.read_timeout"] = "body"`` so that the request log tells the two apart.

The deadline and a callback counting timeouts come from the app's lifespan state
(``vpr_read_timeout_s``, ``vpr_on_read_timeout``), so worker processes each read their own.

A client that half-closes its socket once its request is sent (``shutdown(SHUT_WR)``) still
gets its answer; uvicorn's own protocol drops it (``eof_received``).
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger("app.api")

DEFAULT_READ_TIMEOUT_S = 30.0
STATE_TIMEOUT = "vpr_read_timeout_s"
STATE_CALLBACK = "vpr_on_read_timeout"
SCOPE_FLAG = "vpr.read_timeout"


def _timeout_body(phase: str, seconds: float) -> bytes:
    detail = (
        f"request {phase} not complete after {seconds:g} s (VPR_READ_TIMEOUT_S); connection closed"
    )
    return json.dumps({"detail": detail}).encode()


class DeadlineH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with header and body read deadlines."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deadline: asyncio.TimerHandle | None = None
        self._phase: str | None = None

    @property
    def read_timeout(self) -> float:
        return float(self.app_state.get(STATE_TIMEOUT, DEFAULT_READ_TIMEOUT_S))

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm("headers")

    def data_received(self, data: bytes) -> None:
        if self._phase is None and self.conn.their_state is h11.IDLE:
            self._arm("headers")  # the first bytes of the next request on this connection
        super().data_received(data)
        self._follow()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def eof_received(self) -> bool | None:  # type: ignore[override]
        """The client closed its side. After a complete request (a client that half-closes
        once it has sent it) the answer is still written, then the connection closed; with
        a request incomplete or none, the connection closes now (the client is gone)."""
        cycle = self.cycle
        answering = (
            cycle is not None and not cycle.response_complete and self.conn.their_state is h11.DONE
        )
        if not answering:
            return None  # asyncio closes the transport
        assert cycle is not None
        cycle.keep_alive = False  # no next request can come: close after the answer
        return True  # keep the transport open for writing

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._follow()

    # -- deadlines ----------------------------------------------------------------------
    def _arm(self, phase: str) -> None:
        self._disarm()
        self._phase = phase
        self._deadline = self.loop.call_later(self.read_timeout, self._expired)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
        self._deadline, self._phase = None, None

    def _follow(self) -> None:
        """Switch to the body deadline once the headers are in; none once the body is."""
        state = self.conn.their_state
        if state is h11.SEND_BODY:
            if self._phase != "body":
                self._arm("body")
        elif state is not h11.IDLE or self._phase == "body":
            self._disarm()  # the body is in (IDLE: and the next cycle has begun)

    def _expired(self) -> None:
        phase = self._phase or "headers"
        self._deadline, self._phase = None, None
        if self.transport.is_closing():
            return
        seconds = self.read_timeout
        peer = "%s:%d" % self.client if self.client else "client"  # noqa: UP031
        log.warning(
            json.dumps({"event": "read_timeout", "phase": phase, "peer": peer, "s": seconds})
        )
        callback: Callable[[str], None] | None = self.app_state.get(STATE_CALLBACK)
        if callback is not None:
            callback(phase)
        body = _timeout_body(phase, seconds)
        cycle = self.cycle if phase == "body" else None
        if cycle is not None and not cycle.response_complete:
            cycle.scope[SCOPE_FLAG] = phase  # type: ignore[literal-required]
            if not cycle.response_started:
                self._write_408(body)
            cycle.disconnected = True
            cycle.message_event.set()  # the app's receive() now returns http.disconnect
        elif phase == "headers" or cycle is None:
            self._write_raw_408(body)
        self.transport.close()

    def _write_408(self, body: bytes) -> None:
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]
        try:
            start = h11.Response(status_code=408, headers=headers, reason=b"Request Timeout")
            out = self.conn.send(start) or b""
            out += self.conn.send(h11.Data(data=body)) or b""
            out += self.conn.send(h11.EndOfMessage()) or b""
        except h11.LocalProtocolError:
            return
        self.transport.write(out)

    def _write_raw_408(self, body: bytes) -> None:
        """Before a request's headers are complete h11 has no request to answer: raw bytes."""
        head = (
            b"HTTP/1.1 408 Request Timeout\r\ncontent-type: application/json\r\n"
            b"connection: close\r\ncontent-length: " + str(len(body)).encode() + b"\r\n\r\n"
        )
        self.transport.write(head + body)
