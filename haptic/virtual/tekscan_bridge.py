"""The virtual Tekscan bridge: a TCP server on 127.0.0.1 speaking the real bridge protocol.

It stands in for the bridge program on the sensor's Windows PC: HELLO on connect, FRAMEs
from ``plant.tactile()`` at ``frame_rate_hz`` after the client's START, encoded by the same
codec (:mod:`haptic.drivers.tekscan_bridge`) the real bridge uses. Frames are produced on a
fixed schedule whether or not they can be sent, like a sensor: every tick advances the
sequence number, so a frame that is skipped, corrupted or not sendable shows up in the
client as a sequence gap.

Faults (``tekscan.NAME[=VALUE][@AFTER_S]``; AFTER_S counts from the first START):

- ``gap=P``: skip each frame with probability P (sequence numbers still advance);
- ``stall[=D][@T]``: from T s (default 1) send no frames for D s (default: for good); the
  connection stays open, so the client times out;
- ``disconnect[@T]``: close the streaming connection once at T s (default 1); the next
  connection is served normally (the client reconnects);
- ``garbage=P``: corrupt each message with probability P (a flipped cell byte, so the CRC
  fails, or junk bytes before it);
- ``saturate=N`` / ``dead=N``: N sensels stuck at 255 / at 0;
- ``error[@T]``: from T s (default 1) send an ERROR message and hang up, on every
  connection (a bridge whose TekAPI capture fails);
- ``flood[@T]``: from T s (default 1) send, instead of frames, FRAME messages whose CRC is
  wrong, as fast as the client takes them (a bridge gone bad that never stops sending);
- ``hangup``: on every connection send the HELLO and hang up at once.

It serves one client at a time, as the real bridge does (one sensor, one session): a
second connection gets a BUSY message naming the client that holds the sensor (what it
said about itself in its CLIENT message, its address, since when) and is closed, with no
thread spent on it.
"""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..drivers.tekscan_bridge import (
    MSG_CLIENT,
    MSG_START,
    MSG_STOP,
    BridgeDecoder,
    BridgeHello,
    encode_busy,
    encode_error,
    encode_frame,
    encode_hello,
)
from ..errors import UsageError
from .faults import FaultSpec, faults_for
from .plant import Plant

#: A Tekscan Evolution handle scans a 6077-sized map at about 100 Hz in I-Scan's default
#: setup (assumption, not a measured figure; the real rate comes from the bridge's HELLO).
DEFAULT_FRAME_RATE_HZ = 100.0
BRIDGE_VERSION = "virtual-bridge 1.0"
#: what may queue for one client before new frames are dropped (a client that stops reading)
MAX_PENDING_BYTES = 256 * 1024
#: clients served at once: one sensor, one session
MAX_CLIENTS = 1
#: how long a new connection waits for the holder's connection to go away before it is
#: refused: a client that closes and connects again at once (a reopen) would otherwise race
#: the thread that notices the close
HOLDER_GONE_WAIT_S = 1.0

KNOWN_FAULTS = {
    "gap": "=P skip each frame with probability P (sequence numbers still advance)",
    "stall": "[=D][@T] from T s (default 1) send no frames for D s (default: for good)",
    "disconnect": "[@T] close the connection once at T s (default 1); reconnects are served",
    "garbage": "=P corrupt each message with probability P (CRC failure or junk bytes)",
    "saturate": "=N N sensels stuck at 255",
    "dead": "=N N sensels stuck at 0",
    "error": "[@T] from T s (default 1) send an ERROR message and hang up",
    "flood": "[@T] from T s (default 1) send bad-CRC FRAME messages as fast as the client reads, no frames",
    "hangup": " send the HELLO on every connection, then hang up at once",
}


@dataclass
class _Conn:
    sock: socket.socket
    peer: str
    since_s: float = field(default_factory=time.time)
    who: str = ""  #: what the client said about itself (its CLIENT message)
    pending: bytearray = field(default_factory=bytearray)
    streaming: bool = False
    closed: bool = False
    flooding: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)


class VirtualTekscanBridge:
    """A :class:`~haptic.virtual.rig.VirtualDevice` named ``"tekscan"``."""

    name = "tekscan"

    def __init__(
        self,
        plant: Plant,
        faults: list[FaultSpec] | tuple = (),
        config=None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        frame_rate_hz: float = DEFAULT_FRAME_RATE_HZ,
        sensor_type: str = "6077",
        seed: int | None = None,
    ) -> None:
        if not frame_rate_hz > 0:
            raise UsageError(f"virtual Tekscan frame rate must be > 0 Hz, got {frame_rate_hz}")
        self.plant = plant
        self.host, self.port = host, int(port)
        self.frame_rate_hz = float(frame_rate_hz)
        self.sensor_type = sensor_type
        self.faults = faults_for("tekscan", list(faults), KNOWN_FAULTS)
        self._f = {f.name: f for f in self.faults}
        for name in ("gap", "garbage"):
            if name in self._f and not (
                self._f[name].value is not None and 0.0 <= self._f[name].value <= 1.0
            ):
                raise UsageError(
                    f"fault {self._f[name]}: give a probability, e.g. tekscan.{name}=0.1"
                )
        for name in ("saturate", "dead"):
            if name in self._f:
                v = self._f[name].value
                if v is None or v < 0 or v != int(v):
                    raise UsageError(
                        f"fault {self._f[name]}: give a sensel count, e.g. tekscan.{name}=3"
                    )
        self._rng = random.Random(seed)
        self._np_rng = np.random.default_rng(seed)
        self._stop = threading.Event()
        self._conns: list[_Conn] = []
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._listener: socket.socket | None = None
        self._t0 = time.monotonic()
        self._stream_t0: float | None = None
        self._disconnected_once = False
        self._stuck: tuple[np.ndarray, np.ndarray] | None = None  # (flat indices, values)
        self.seq = 0
        #: frames not sent, by reason (for tests and debugging)
        self.skipped = {"gap": 0, "stall": 0, "backlog": 0}
        self.refused = 0  #: connections turned away (over MAX_CLIENTS)
        self.accepted = 0
        self.flooded_bytes = 0

    # -- VirtualDevice ------------------------------------------------------------------------

    def start(self) -> dict:
        first = np.asarray(self.plant.tactile())
        if first.ndim != 2:
            raise UsageError(f"plant.tactile() must be (rows, cols), got shape {first.shape}")
        self.rows, self.cols = first.shape
        self._stuck = self._choose_stuck(first.size)
        lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        lst.bind((self.host, self.port))
        lst.listen(8)
        lst.settimeout(0.1)
        self._listener = lst
        self.port = lst.getsockname()[1]
        self._t0 = time.monotonic()
        for target in (self._accept_loop, self._produce_loop):
            t = threading.Thread(target=target, name=f"tekscan-{target.__name__}", daemon=True)
            t.start()
            self._threads.append(t)
        return {"host": self.host, "port": self.port}

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        with self._lock:
            conns, self._conns = self._conns, []
        for c in conns:
            self._close(c)

    @property
    def hello(self) -> BridgeHello:
        return BridgeHello(
            self.rows, self.cols, self.frame_rate_hz, self.sensor_type, BRIDGE_VERSION
        )

    @property
    def clients(self) -> int:
        with self._lock:
            return sum(1 for c in self._conns if not c.closed)

    # -- threads ------------------------------------------------------------------------------

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, addr = self._listener.accept()  # type: ignore[union-attr]
            except TimeoutError:
                continue
            except OSError:
                return
            holders = self._holders()
            if holders:
                # no thread for it: say who holds the sensor and close, so a client in a
                # loop cannot exhaust us
                self.refused += 1
                try:
                    sock.settimeout(0.1)
                    sock.sendall(encode_busy(_describe(holders[0]), t_us=self._t_us()))
                except OSError:
                    pass
                sock.close()
                continue
            self.accepted += 1
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            conn = _Conn(sock, f"{addr[0]}:{addr[1]}")
            with self._lock:
                self._conns.append(conn)
            self._offer(conn, encode_hello(self.hello, t_us=self._t_us()))
            if "hangup" in self._f:
                self._flush(conn)
                self._close(conn)
                continue
            t = threading.Thread(
                target=self._serve_conn, args=(conn,), name="tekscan-conn", daemon=True
            )
            t.start()

    def _holders(self) -> list[_Conn]:
        """The connections that hold the sensor, after waiting a moment for a holder that is
        going away (closed at its end, not yet noticed here)."""
        deadline = time.monotonic() + HOLDER_GONE_WAIT_S
        while True:
            with self._lock:
                held = [c for c in self._conns if not c.closed]
            if len(held) < MAX_CLIENTS or time.monotonic() > deadline or self._stop.is_set():
                return held if len(held) >= MAX_CLIENTS else []
            self._stop.wait(0.01)

    def _serve_conn(self, conn: _Conn) -> None:
        decoder = BridgeDecoder()
        while not self._stop.is_set() and not conn.closed:
            try:
                r, _, _ = select.select([conn.sock], [], [], 0.1)
            except (OSError, ValueError):
                break
            if not r:
                continue
            try:
                data = conn.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                break
            if not data:
                break
            for m in decoder.feed(data):
                if m.type == MSG_START:
                    if self._stream_t0 is None:
                        self._stream_t0 = time.monotonic()
                    conn.streaming = True
                elif m.type == MSG_STOP:
                    conn.streaming = False
                elif m.type == MSG_CLIENT:
                    conn.who = m.payload.decode("utf-8", errors="replace")
        self._close(conn)

    def _produce_loop(self) -> None:
        period = 1.0 / self.frame_rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -1.0:  # far behind (machine stalled): resume the schedule from now
                next_t = time.monotonic()
            self.seq += 1
            with self._lock:
                streaming = [c for c in self._conns if c.streaming and not c.closed]
            for c in list(self._conns):
                self._flush(c)
            if not streaming:
                continue
            self._tick(streaming, next_t)

    def _tick(self, conns: list[_Conn], tick_t: float) -> None:
        # the faults' clock is the frame's scheduled time, not this thread's wake-up: frames
        # made late on a busy machine fall in the fault window they were due in
        since = tick_t - (self._stream_t0 if self._stream_t0 is not None else tick_t)
        if "error" in self._f and since >= _after(self._f["error"]):
            for c in conns:
                self._offer(
                    c,
                    encode_error(
                        "TekCaptureDataFrame failed (virtual fault tekscan.error)",
                        t_us=self._t_us(),
                    ),
                )
                self._flush(c)
                self._close(c)
            return
        if (
            "disconnect" in self._f
            and not self._disconnected_once
            and since >= _after(self._f["disconnect"])
        ):
            self._disconnected_once = True
            for c in conns:
                self._close(c)
            return
        if "flood" in self._f and since >= _after(self._f["flood"]):
            for c in conns:
                if not c.flooding:
                    c.flooding = True
                    threading.Thread(
                        target=self._flood, args=(c,), name="tekscan-flood", daemon=True
                    ).start()
            return
        if "stall" in self._f:
            f = self._f["stall"]
            start = _after(f)
            if since >= start and (f.value is None or since < start + f.value):
                self.skipped["stall"] += 1
                return
        if "gap" in self._f and self._rng.random() < (self._f["gap"].value or 0.0):
            self.skipped["gap"] += 1
            return
        cells = self._image()
        msg = encode_frame(self.seq, self._t_us(), cells)
        for c in conns:
            data = msg
            if "garbage" in self._f and self._rng.random() < (self._f["garbage"].value or 0.0):
                data = self._corrupt(msg)
            self._offer(c, data)

    def _flood(self, conn: _Conn) -> None:
        """Bad-CRC FRAMEs to ``conn`` as fast as its socket takes them, until it closes."""
        bad = bytearray(encode_frame(self.seq, self._t_us(), self._image()))
        bad[-1] ^= 0xFF  # the CRC: a plausible header and a frame's length, never valid
        burst = bytes(bad) * max(1, 65536 // len(bad))
        while not self._stop.is_set() and not conn.closed:
            try:
                select.select([], [conn.sock], [], 0.1)
                with conn.lock:
                    if conn.closed:
                        return
                    n = conn.sock.send(burst)
                self.flooded_bytes += n
            except (BlockingIOError, InterruptedError):
                continue
            except (OSError, ValueError):
                break
        self._close(conn)

    # -- helpers ------------------------------------------------------------------------------

    def _t_us(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6)

    def _image(self) -> np.ndarray:
        img = np.asarray(self.plant.tactile())
        if img.shape != (self.rows, self.cols):
            raise RuntimeError(f"plant.tactile() changed shape to {img.shape}")
        img = np.clip(img, 0, 255).astype(np.uint8)
        if self._stuck is not None and self._stuck[0].size:
            img = img.copy()
            img.flat[self._stuck[0]] = self._stuck[1]
        return img

    def _choose_stuck(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        n_sat = int(self._f["saturate"].value) if "saturate" in self._f else 0
        n_dead = int(self._f["dead"].value) if "dead" in self._f else 0
        if n_sat + n_dead > size:
            raise UsageError(
                f"tekscan.saturate + tekscan.dead = {n_sat + n_dead} sensels, the sensor has {size}"
            )
        idx = self._np_rng.choice(size, size=n_sat + n_dead, replace=False)
        values = np.array([255] * n_sat + [0] * n_dead, dtype=np.uint8)
        return idx, values

    def _corrupt(self, msg: bytes) -> bytes:
        if self._rng.random() < 0.5:
            b = bytearray(msg)
            i = self._rng.randrange(24, len(b) - 4) if len(b) > 28 else self._rng.randrange(len(b))
            b[i] ^= 0xFF
            return bytes(b)
        junk = bytes(self._rng.randrange(256) for _ in range(self._rng.randrange(1, 17)))
        return junk + msg

    def _offer(self, conn: _Conn, data: bytes) -> None:
        with conn.lock:
            if conn.closed:
                return
            if len(conn.pending) > MAX_PENDING_BYTES:
                self.skipped["backlog"] += 1
                return
            conn.pending += data
        self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        with conn.lock:
            if conn.closed or not conn.pending:
                return
            try:
                n = conn.sock.send(conn.pending)
                del conn.pending[:n]
                return
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                pass
        self._close(conn)

    def _close(self, conn: _Conn) -> None:
        with conn.lock:
            if conn.closed:
                return
            conn.closed = True
            conn.streaming = False
            try:
                conn.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.sock.close()
        with self._lock:
            if conn in self._conns:
                self._conns.remove(conn)


def _describe(conn: _Conn) -> str:
    """``haptic collect, pid 4242 on labpc (127.0.0.1:50412), since 14:03``."""
    since = time.strftime("%H:%M", time.localtime(conn.since_s))
    who = f"{conn.who} ({conn.peer})" if conn.who else conn.peer
    return f"{who}, since {since}"


def _after(f: FaultSpec) -> float:
    """When a timed fault begins, in seconds after the first START (default 1 s)."""
    return f.after_s if f.after_s is not None else 1.0


def make_virtual_bridge(plant: Plant, faults: list[FaultSpec], config) -> VirtualTekscanBridge:
    """The rig's factory for the ``"tekscan"`` device."""
    return VirtualTekscanBridge(plant, faults, config)
