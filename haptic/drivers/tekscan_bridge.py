"""Live Tekscan frames over TCP from the bridge on the sensor's Windows PC.

Tekscan ships no Linux driver, so a small bridge program beside the sensor handle reads
frames through Tekscan's TekAPI and serves them over TCP (``firmware_notes/tekscan_bridge.md``
documents the protocol byte by byte; ``firmware_notes/tekscan_bridge/bridge_windows.py`` is
the reference bridge and imports this module, so both ends encode the same bytes).

The messages (magic "TK", version, type, length, seq, t_us, payload, CRC-32) and their
codec are :mod:`.tekscan_wire`, which does no I/O and whose names are importable from here
too. The bridge sends HELLO on connect and FRAMEs after the client's START. This module is
the client (:class:`TekscanBridgeClient`): it connects, reconnects, counts dropped frames
from sequence gaps and times out with an error naming host:port.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import sys
import time
import zlib  # noqa: F401 (the codec's checksum, reached as tekscan_bridge.zlib)
from dataclasses import dataclass

import numpy as np

from ..errors import DeviceInUseError, TekscanError
from .tekscan import Frame
from .tekscan_wire import (  # noqa: F401 (the codec's names, where both ends import them)
    CRC,
    CRC_SIZE,
    FRAME_HEAD,
    HEADER,
    HEADER_SIZE,
    HELLO_HEAD,
    MAGIC,
    MAX_PAYLOAD,
    MAX_SIDE,
    MSG_BUSY,
    MSG_CLIENT,
    MSG_ERROR,
    MSG_FRAME,
    MSG_HELLO,
    MSG_START,
    MSG_STOP,
    PROTOCOL_VERSION,
    SEQ_MODULO,
    TYPE_NAMES,
    BridgeDecoder,
    BridgeHello,
    Message,
    encode_busy,
    encode_client,
    encode_error,
    encode_frame,
    encode_hello,
    encode_message,
    encode_start,
    encode_stop,
    parse_frame,
    parse_hello,
)

log = logging.getLogger(__name__)


#: the most bytes one :meth:`TekscanBridgeClient.read_available` takes off the socket, and
#: the most time it spends receiving: a 28 x 50 frame is 1.4 kB, 100 Hz is 140 kB/s, so
#: 256 KiB is more than a second of backlog per 10 ms control step, and a bridge flooding
#: bytes (or garbage) can cost one step no more than that
DRAIN_MAX_BYTES = 256 * 1024
DRAIN_MAX_S = 0.005
#: one recv() at most this big
RECV_BYTES = 16 * 1024
#: back-off between reconnect attempts: the first after RECONNECT_BACKOFF_MIN_S, each next
#: one twice as long, at most RECONNECT_BACKOFF_MAX_S; back to the minimum once a FRAME
#: arrives (a bridge that says HELLO and hangs up is not a working bridge)
RECONNECT_BACKOFF_MIN_S = 0.05
RECONNECT_BACKOFF_MAX_S = 2.0

HINT_NOT_RUNNING = "is the bridge running on the Tekscan PC? see firmware_notes/tekscan_bridge.md"


# -- client --------------------------------------------------------------------------------


def client_identity() -> str:
    """What this client tells the bridge about itself (named to a second client it refuses)."""
    import os

    from .exclusive import command_name

    return f"{command_name(sys.argv)}, pid {os.getpid()} on {socket.gethostname()}"


@dataclass(frozen=True)
class LiveFrame:
    """A live :class:`Frame` (index = bridge sequence number, t_s = bridge clock) and the
    host's ``time.monotonic()`` when it arrived: the recorder needs both clocks."""

    frame: Frame
    t_host_s: float
    raw: np.ndarray  #: (rows, cols) uint8, the cells as they came over the wire

    @property
    def index(self) -> int:
        return self.frame.index

    @property
    def t_s(self) -> float:
        return self.frame.t_s


@dataclass
class BridgeStats:
    frames: int = 0  #: frames received
    dropped: int = (
        0  #: frames missing from sequence gaps (lost at the bridge, corrupted, or while away)
    )
    reconnects: int = 0  #: connections re-opened after a drop
    reconnect_attempts: int = 0  #: tries to re-open (successful or not), paced by the back-off
    corrupt: int = 0  #: messages that failed their CRC or layout
    garbage_bytes: int = 0
    out_of_order: int = 0  #: frames whose sequence number went backwards (ignored)


class TekscanBridgeClient:
    """The Linux end of the bridge: ``with TekscanBridgeClient(host, port) as c: c.read(10)``.

    ``timeout_s`` bounds the connect, the wait for HELLO, and how long :meth:`read` waits
    without a valid frame (bytes that are not a frame, however many, do not count). With
    ``reconnect`` a dropped connection is re-opened (counted in ``stats.reconnects``),
    attempts spaced by a bounded exponential back-off (:data:`RECONNECT_BACKOFF_MIN_S`
    doubling to :data:`RECONNECT_BACKOFF_MAX_S`), until ``timeout_s`` has passed without a
    frame.
    """

    def __init__(
        self, host: str, port: int, *, timeout_s: float = 2.0, reconnect: bool = True
    ) -> None:
        self.host, self.port = host, int(port)
        self.timeout_s = float(timeout_s)
        self.reconnect = reconnect
        self.where = f"{host}:{self.port}"
        self.stats = BridgeStats()
        self.hello: BridgeHello | None = None
        self._sock: socket.socket | None = None
        self._decoder = BridgeDecoder()
        self._ready: list[LiveFrame] = []
        self._last_seq: int | None = None
        self._lost_at: float | None = None
        self._opened = False
        self._last_frame_host_s: float | None = None
        self._backoff_s = RECONNECT_BACKOFF_MIN_S
        self._next_attempt_s = 0.0

    # -- lifecycle --------------------------------------------------------------------------

    def __enter__(self) -> TekscanBridgeClient:
        if not self._opened:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> BridgeHello:
        """Connect, read the HELLO, start the stream."""
        self._connect()
        self._opened = True
        assert self.hello is not None
        return self.hello

    def close(self) -> None:
        sock, self._sock = self._sock, None
        self._opened = False
        if sock is None:
            return
        try:
            sock.setblocking(True)
            sock.settimeout(0.2)
            sock.sendall(encode_stop())
        except OSError:
            pass
        sock.close()

    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def seconds_since_last_frame(self) -> float | None:
        if self._last_frame_host_s is None:
            return None
        return time.monotonic() - self._last_frame_host_s

    # -- reading ----------------------------------------------------------------------------

    def read_available(self) -> list[LiveFrame]:
        """The frames that have arrived, without waiting (may be empty). Takes at most
        :data:`DRAIN_MAX_BYTES` off the socket and spends at most about :data:`DRAIN_MAX_S`
        receiving; what is left waits for the next call."""
        self._require_open()
        self._pump(0.0)
        out, self._ready = self._ready, []
        return out

    def read(self, n: int = 1, timeout_s: float | None = None) -> list[LiveFrame]:
        """Wait for ``n`` frames; TekscanError when no frame comes for ``timeout_s``."""
        self._require_open()
        limit = self.timeout_s if timeout_s is None else float(timeout_s)
        progress_at = time.monotonic()
        have = len(self._ready)
        while len(self._ready) < n:
            now = time.monotonic()
            if len(self._ready) > have:
                have, progress_at = len(self._ready), now
            remaining = progress_at + limit - now
            if remaining <= 0:
                raise TekscanError(
                    f"no frame from the Tekscan bridge at {self.where} for {limit:g} s",
                    port=self.where,
                    hint="is the sensor handle plugged in and the bridge streaming? "
                    "see firmware_notes/tekscan_bridge.md",
                )
            self._pump(remaining)
        out, self._ready = self._ready[:n], self._ready[n:]
        return out

    # -- internals --------------------------------------------------------------------------

    def _require_open(self) -> None:
        if not self._opened:
            raise TekscanError(
                f"the Tekscan bridge client for {self.where} is not open",
                port=self.where,
                hint="call open() or use it as a context manager",
            )

    def _connect(self, keep_lost: bool = False) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except ConnectionRefusedError:
            raise TekscanError(
                f"cannot connect to the Tekscan bridge at {self.where}: connection refused",
                port=self.where,
                hint=HINT_NOT_RUNNING,
            ) from None
        except TimeoutError:
            raise TekscanError(
                f"no answer from {self.where} within {self.timeout_s:g} s",
                port=self.where,
                hint=HINT_NOT_RUNNING + " (and the firewall lets the port in?)",
            ) from None
        except OSError as exc:
            raise TekscanError(
                f"cannot connect to the Tekscan bridge at {self.where}: {exc.strerror or exc}",
                port=self.where,
                hint="check tekscan.host and tekscan.port in haptic.toml",
            ) from None
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            decoder = BridgeDecoder()
            # the bridge sends its HELLO first: a FRAME header before it is a false magic, and
            # taking its length (up to 1 MiB) would cost a 1 MiB checksum for every one of them
            decoder.frame_payload = 0
            hello = self._await_hello(sock, decoder)
            if self.hello is not None and (hello.rows, hello.cols) != (
                self.hello.rows,
                self.hello.cols,
            ):
                raise TekscanError(
                    f"the Tekscan bridge at {self.where} came back with a {hello.rows}x{hello.cols} "
                    f"sensor instead of {self.hello.rows}x{self.hello.cols}",
                    port=self.where,
                )
            sock.settimeout(self.timeout_s)
            sock.sendall(encode_client(client_identity()) + encode_start())
            sock.setblocking(False)
        except OSError as exc:  # it hung up after its HELLO
            sock.close()
            raise TekscanError(
                f"the Tekscan bridge at {self.where} dropped the connection after its HELLO: "
                f"{exc.strerror or exc}",
                port=self.where,
                hint=HINT_NOT_RUNNING,
            ) from None
        except BaseException:
            sock.close()
            raise
        decoder.frame_payload = FRAME_HEAD.size + hello.rows * hello.cols
        self._carry_decoder_counts()
        self._decoder, self._sock, self.hello = decoder, sock, hello
        if not keep_lost:
            self._lost_at = None

    def _await_hello(self, sock: socket.socket, decoder: BridgeDecoder) -> BridgeHello:
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            sock.settimeout(remaining)
            try:
                data = sock.recv(65536)
            except TimeoutError:
                break
            except OSError as exc:
                raise TekscanError(
                    f"the Tekscan bridge at {self.where} dropped the connection before its HELLO: "
                    f"{exc.strerror or exc}",
                    port=self.where,
                    hint=HINT_NOT_RUNNING,
                ) from None
            if not data:
                raise TekscanError(
                    f"{self.where} closed the connection before sending a HELLO",
                    port=self.where,
                    hint="is that port the Tekscan bridge? " + HINT_NOT_RUNNING,
                )
            for m in decoder.feed(data):
                if m.type == MSG_ERROR:
                    raise self._bridge_error(m)
                if m.type == MSG_BUSY:
                    text = m.payload.decode("utf-8", errors="replace")
                    raise DeviceInUseError(
                        f"the Tekscan bridge at {self.where} is in use by {text}",
                        port=self.where,
                        hint="the bridge serves one client per sensor: wait for that session "
                        "to end, or stop it",
                    )
                if m.type == MSG_HELLO:
                    try:
                        return parse_hello(m.payload)
                    except (ValueError, struct.error, IndexError):
                        raise TekscanError(
                            f"the Tekscan bridge at {self.where} sent a malformed HELLO",
                            port=self.where,
                        ) from None
            self._check_version(decoder)
        self._check_version(decoder)
        raise TekscanError(
            f"connected to {self.where} but no HELLO came within {self.timeout_s:g} s",
            port=self.where,
            hint="is that port the Tekscan bridge? " + HINT_NOT_RUNNING,
        )

    def _check_version(self, decoder: BridgeDecoder) -> None:
        if decoder.wrong_version is not None:
            raise TekscanError(
                f"the Tekscan bridge at {self.where} speaks protocol version "
                f"{decoder.wrong_version}, this client version {PROTOCOL_VERSION}",
                port=self.where,
                hint="run the bridge from the same haptic version",
            )

    def _bridge_error(self, m: Message) -> TekscanError:
        text = m.payload.decode("utf-8", errors="replace")
        return TekscanError(
            f"the Tekscan bridge at {self.where} reports: {text}",
            port=self.where,
            hint="see the bridge's console on the Tekscan PC",
        )

    def _carry_decoder_counts(self) -> None:
        self.stats.corrupt += self._decoder.corrupt
        self.stats.garbage_bytes += self._decoder.garbage_bytes
        self._decoder.corrupt = self._decoder.garbage_bytes = 0

    def _pump(self, wait_s: float) -> None:
        """Receive what arrives within ``wait_s`` (returns at the first data), at most
        :data:`DRAIN_MAX_BYTES` and about :data:`DRAIN_MAX_S` of receiving: a bridge that
        never stops sending must not keep the caller here."""
        if self._sock is None:
            self._try_reconnect(wait_s)
            return
        try:
            r, _, _ = select.select([self._sock], [], [], max(wait_s, 0.0))
        except (OSError, ValueError):
            r = [self._sock]
        if not r:
            return
        taken = 0
        until = time.monotonic() + DRAIN_MAX_S
        while self._sock is not None:
            try:
                data = self._sock.recv(min(RECV_BYTES, DRAIN_MAX_BYTES - taken))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self._on_disconnect()
                return
            taken += len(data)
            self._handle(self._decoder.feed(data))
            if taken >= DRAIN_MAX_BYTES or time.monotonic() >= until:
                break
        self._carry_decoder_counts()

    def _handle(self, messages: list[Message]) -> None:
        now = time.monotonic()
        self._check_version(self._decoder)
        for m in messages:
            if m.type == MSG_FRAME:
                try:
                    raw = parse_frame(m.payload)
                except (ValueError, struct.error):
                    self.stats.corrupt += 1
                    continue
                hello = self.hello
                if hello is not None and raw.shape != (hello.rows, hello.cols):
                    # the right size in another shape (say 8 x 3 for 4 x 6): CRC and length
                    # hold, but these are not this sensor's cells
                    self.stats.corrupt += 1
                    continue
                if self._last_seq is not None:
                    gap = (m.seq - self._last_seq) % SEQ_MODULO
                    if gap == 0 or gap > SEQ_MODULO // 2:
                        self.stats.out_of_order += 1
                        continue
                    self.stats.dropped += gap - 1
                self._last_seq = m.seq
                frame = Frame(
                    index=m.seq,
                    t_s=m.t_us / 1e6,
                    cells=raw.astype(np.float64),
                    mask=np.ones(raw.shape, dtype=bool),
                )
                self._ready.append(LiveFrame(frame, now, raw))
                self.stats.frames += 1
                self._last_frame_host_s = now
                self._lost_at = None  # a working link again: the next drop starts afresh
                self._backoff_s = RECONNECT_BACKOFF_MIN_S
            elif m.type == MSG_ERROR:
                raise self._bridge_error(m)
            # a HELLO mid-stream or a type this client does not know: nothing to do

    def _on_disconnect(self) -> None:
        self._carry_decoder_counts()
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        if not self.reconnect:
            raise TekscanError(
                f"the Tekscan bridge at {self.where} closed the connection",
                port=self.where,
                hint=HINT_NOT_RUNNING,
            )
        now = time.monotonic()
        if self._lost_at is None:
            self._lost_at = now
            log.info(
                "lost the Tekscan bridge at %s; reconnecting (back-off %.2f s)",
                self.where,
                self._backoff_s,
            )
        # never straight back: a bridge that accepts and hangs up would be hammered
        self._next_attempt_s = max(self._next_attempt_s, now + self._backoff_s)
        self._try_reconnect(0.0)

    def _give_up_if_lost_too_long(self, why: str) -> None:
        lost_at = self._lost_at if self._lost_at is not None else time.monotonic()
        self._lost_at = lost_at
        if time.monotonic() - lost_at > self.timeout_s:
            raise TekscanError(
                f"lost the Tekscan bridge at {self.where} and could not get a frame again "
                f"for {self.timeout_s:g} s ({self.stats.reconnect_attempts} reconnect attempts"
                f"{': ' + why if why else ''})",
                port=self.where,
                hint=HINT_NOT_RUNNING,
            )

    def _try_reconnect(self, wait_s: float) -> None:
        if not self.reconnect:
            raise TekscanError(
                f"not connected to the Tekscan bridge at {self.where}", port=self.where
            )
        self._give_up_if_lost_too_long("")
        now = time.monotonic()
        if now < self._next_attempt_s:
            # back-off: wait (as much of it as the caller allows), do not connect yet
            time.sleep(min(max(wait_s, 0.0), self._next_attempt_s - now))
            return
        self.stats.reconnect_attempts += 1
        log.debug("reconnect attempt %d to %s", self.stats.reconnect_attempts, self.where)
        self._next_attempt_s = now + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2, RECONNECT_BACKOFF_MAX_S)
        try:
            self._connect(keep_lost=True)
        except TekscanError as exc:
            self._give_up_if_lost_too_long(exc.message)
            return
        self.stats.reconnects += 1
        log.info(
            "reconnected to the Tekscan bridge at %s (reconnect %d)",
            self.where,
            self.stats.reconnects,
        )
