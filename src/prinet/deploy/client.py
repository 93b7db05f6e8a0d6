"""The edge's side of the wire: a ZeroMQ DEALER that keeps several requests in flight and loses none.

Every request has a sequence number and stays in ``pending`` until its reply arrives. When the oldest one
has waited ``timeout_s`` (a server killed, restarting, or unreachable), the socket is closed, a fresh one
connects, and every pending request is sent again in order; a reply whose sequence number is no longer
pending (the first answer to a resent request came after all) is counted in ``duplicates`` and dropped, so
each frame is answered exactly once. After ``retries`` resends in a row without any reply the client gives
up with an ``OSError`` naming the address.

The client sends the bytes it is given, in any wire version (it tells a map from an array by the first byte),
and keeps ``pending`` and ``replies`` keyed by the caller's full sequence number. A version-2 or -3 message
carries only that number mod 2^16, so such a reply is matched through ``_wire`` (wire seq -> full seq of the
v2 / v3 requests in flight), and the reply stored in ``replies`` has its ``seq`` set back to the full number. That is unambiguous
because two requests in flight never share a wire seq (``submit`` refuses the second; with consecutive
numbers it cannot happen below 65 536 in flight), and a stale reply cannot reach a later request of the same
wire seq: each socket carries each request once, and what was in flight on a closed socket is lost with it.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import OrderedDict
from pathlib import Path

import zmq

from prinet.deploy.codec import SEQ_MODULUS, Reply, WireError, decode_reply, wire_version
from prinet.deploy.keys import client_keys

log = logging.getLogger(__name__)


class ServerError(ValueError):
    """The server answered a request with an error reply (the request was valid to the client)."""


class LatentClient:
    """Requests (already encoded) -> replies, at most ``window`` in flight; see the module docstring."""

    def __init__(
        self,
        address: str,
        window: int = 8,
        timeout_s: float = 2.0,
        retries: int = 10,
        auth_dir: str | Path | None = None,
    ) -> None:
        if window < 1 or timeout_s <= 0 or retries < 0:
            raise ValueError(
                f"client: expected window >= 1, timeout > 0, retries >= 0, found {window}, {timeout_s}, {retries}"
            )
        self.address, self.window, self.timeout_s, self.retries = address, window, timeout_s, retries
        self.keys = client_keys(auth_dir) if auth_dir is not None else None
        self.context = zmq.Context()
        self.socket: zmq.Socket | None = None
        self.pending: OrderedDict[int, tuple[bytes, float]] = OrderedDict()  # seq -> (message, last send)
        self._wire: dict[int, int] = {}  # v2 / v3 requests in flight: seq mod 2^16 -> seq
        self.first_sent: dict[int, float] = {}
        self.replies: dict[int, Reply] = {}
        self.latency_s: dict[int, float] = {}
        self.bytes_sent = 0  # first sends only (resends are the fault's cost, not the format's)
        self.resends = 0
        self.duplicates = 0
        self._quiet_resends = 0
        self._connect()

    def _connect(self) -> None:
        if self.socket is not None:
            self.socket.close(linger=0)
        sock = self.context.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        if self.keys is not None:
            sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = self.keys
        sock.connect(self.address)
        self.socket = sock

    @property
    def full(self) -> bool:
        return len(self.pending) >= self.window

    def submit(self, seq: int, message: bytes) -> None:
        """Send request ``seq`` (``message`` must carry it, mod 2^16 in versions 2 and 3), first waiting (and
        collecting replies) while ``window`` are in flight."""
        if seq in self.pending or seq in self.replies:
            raise ValueError(f"client: sequence number {seq} already used")
        while self.full:
            self.wait()
        short = wire_version(message) >= 2  # a 16-bit wire seq
        if short and seq % SEQ_MODULUS in self._wire:
            raise ValueError(
                f"client: sequence number {seq} has the wire seq of {self._wire[seq % SEQ_MODULUS]}, still "
                f"in flight (version 2 and 3 numbers in flight must differ mod {SEQ_MODULUS})"
            )
        now = time.perf_counter()
        self._send(message)
        self.pending[seq] = (message, now)
        if short:
            self._wire[seq % SEQ_MODULUS] = seq
        self.first_sent[seq] = now
        self.bytes_sent += len(message)

    def drain(self) -> None:
        """Wait until every request sent has its reply."""
        while self.pending:
            self.wait()

    def wait(self, other: zmq.Socket | None = None) -> bool:
        """Take the replies that arrive until ``other`` (if given) is readable: True when it is. Waits at most
        until the oldest pending request's deadline, and resends when that passes (forever, with neither)."""
        poller = zmq.Poller()
        poller.register(self.socket, zmq.POLLIN)
        if other is not None:
            poller.register(other, zmq.POLLIN)
        wait_ms = None
        if self.pending:
            oldest = next(iter(self.pending.values()))[1]
            wait_ms = max(0.0, (oldest + self.timeout_s - time.perf_counter()) * 1000)
        elif other is None:
            return False
        events = dict(poller.poll(wait_ms))
        if self.socket in events:
            while True:
                try:
                    frames = self.socket.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                self._handle(frames)
        elif not events and self.pending:
            self._resend()
        return other is not None and other in events

    def _handle(self, frames: list[bytes]) -> None:
        try:
            reply = decode_reply(frames[-1])
        except WireError as exc:
            raise ServerError(f"--server {self.address}: unreadable reply ({exc})") from None
        seq = self._pending_seq(reply)
        if not reply.ok:
            which = reply.seq if seq is None else seq
            raise ServerError(f"--server {self.address}: request {which} refused: {reply.error}")
        if seq is None:
            self.duplicates += 1
            return
        del self.pending[seq]
        if reply.version >= 2:
            del self._wire[reply.seq]
        self.replies[seq] = dataclasses.replace(reply, seq=seq)
        self.latency_s[seq] = time.perf_counter() - self.first_sent[seq]
        self._quiet_resends = 0

    def _pending_seq(self, reply: Reply) -> int | None:
        """The full sequence number of the pending request ``reply`` answers (None: none, a duplicate)."""
        if reply.seq is None:
            return None
        if reply.version >= 2:
            return self._wire.get(reply.seq)
        sent = self.pending.get(reply.seq)
        return reply.seq if sent is not None and wire_version(sent[0]) == 1 else None

    def _resend(self) -> None:
        if self._quiet_resends >= self.retries:
            raise OSError(
                f"--server {self.address}: no reply for {len(self.pending)} requests after "
                f"{self.retries} reconnects of {self.timeout_s:g} s each"
            )
        self._quiet_resends += 1
        self.resends += 1
        log.warning(
            "no reply from %s in %.1f s: reconnecting, resending %d requests",
            self.address,
            self.timeout_s,
            len(self.pending),
        )
        self._connect()
        now = time.perf_counter()
        for seq, (message, _) in list(self.pending.items()):
            self._send(message)
            self.pending[seq] = (message, now)

    def _send(self, message: bytes) -> None:
        """Send without blocking: a request a socket cannot take (a DEALER with no pipe blocks its sender for
        ever) stays pending and is resent when its timeout passes, so the retries bound it."""
        try:
            self.socket.send(message, zmq.NOBLOCK, copy=True)
        except zmq.Again:
            log.debug("client: %s took no request (no connected peer)", self.address)

    def close(self) -> None:
        if self.socket is not None:
            self.socket.close(linger=0)
            self.socket = None
        self.context.term()

    def __enter__(self) -> LatentClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
