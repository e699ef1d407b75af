"""Reference Tekscan bridge for the Windows PC of the sensor handle.

    python bridge_windows.py --tekapi-dir "C:\\Tekscan\\TekAPI" --map-file "C:\\...\\6077.mp"
    python bridge_windows.py --fake            # no sensor: synthetic frames, to test the network

It reads frames from the Tekscan Evolution handle through Tekscan's TekAPI (the .NET
assembly of the OEM Toolkit) via pythonnet, and serves them over TCP with the protocol of
``firmware_notes/tekscan_bridge.md``. The bytes come from the same codec module the Linux
client uses (``haptic.drivers.tekscan_bridge``), imported from this checkout, so both ends
cannot drift apart.

UNTESTED HERE: the TekAPI half (class ``TekApiSensor``) has never run. It was written from
Tekscan's own C# sample for the OEM Toolkit (Hardware_Demo.cs: TekInitializeHardware,
TekEnumerateHandles, TekClaimSensor, TekInitializeSensor, TekGetSensorRows/Columns,
TekCaptureDataFrame, TekReleaseSensor, TekDeinitializeHardware) and pythonnet's rules for
``out``/``ref`` parameters; check every call against the TekAPI documentation of your
licence before trusting it. The network half (``--fake``) is exercised by the project's
tests on Linux against the real client.

Requirements on the Windows PC: 64-bit Python 3.11+, ``pip install numpy pythonnet``, this
repository checked out (only ``haptic/drivers`` and ``haptic/errors.py`` are imported),
the TekAPI DLL, and no other Tekscan program holding the handle: the OEM Toolkit sample
says all Tekscan software must be closed while it owns the hardware.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import threading
import time

import numpy as np

# Import the codec from this checkout (two folders up), installed or not.
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))
from haptic.drivers.tekscan_bridge import (  # noqa: E402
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

BRIDGE_VERSION = "haptic-bridge-windows 1.0"
SEND_TIMEOUT_S = 0.5  #: a client that does not read for this long is dropped
MAX_CAPTURE_ERRORS = 20  #: consecutive failed captures before clients are told and cut off
#: a new client waits this long for the one holding the sensor to go (a reopen) before BUSY
HOLDER_GONE_WAIT_S = 1.0


class TekApiSensor:
    """One sensor on an Evolution handle, through TekAPI (pythonnet). UNTESTED, see above."""

    def __init__(
        self, tekapi_dir: str, map_file: str, frame_period_us: int, sensitivity: int
    ) -> None:
        import clr  # pythonnet

        sys.path.append(tekapi_dir)
        clr.AddReference(os.path.join(tekapi_dir, "TekAPI.dll"))
        from TekAPI import CTekAPI  # type: ignore[import-not-found]

        self.api = CTekAPI
        self.api.TekSetMapFileDirectory(os.path.dirname(map_file))
        self.api.TekInitializeHardware()
        # pythonnet returns (return value, out values...) and needs a placeholder per out/ref
        err, serials = self.api.TekEnumerateHandles(None)
        if err != 0 or not serials or len(serials) == 0:
            raise RuntimeError(f"TekEnumerateHandles found no Evolution handle (error {err})")
        self.serial = str(serials[0])
        self.api.TekClaimSensor(serials, map_file)
        self.api.TekInitializeSensor(self.serial, int(frame_period_us))
        self.api.TekSetSensitivityLevel(self.serial, int(sensitivity))
        err_r, self.rows = self.api.TekGetSensorRows(self.serial, 0)
        err_c, self.cols = self.api.TekGetSensorColumns(self.serial, 0)
        if err_r != 0 or err_c != 0:
            raise RuntimeError(f"TekGetSensorRows/Columns failed ({err_r}, {err_c})")
        self.rows, self.cols = int(self.rows), int(self.cols)

    def capture(self, timeout_ms: int = 100) -> np.ndarray | None:
        """(rows, cols) uint8, or None when TekCaptureDataFrame reports an error."""
        err, data = self.api.TekCaptureDataFrame(self.serial, int(timeout_ms), None)
        if err != 0 or data is None:
            return None
        try:
            flat = np.frombuffer(bytes(data), dtype=np.uint8)  # pythonnet 3 byte[] -> bytes
        except TypeError:
            flat = np.fromiter(data, dtype=np.uint8, count=len(data))
        # Tekscan's sample prints a new line every `columns` values: row-major, like the wire
        return flat[: self.rows * self.cols].reshape(self.rows, self.cols)

    def close(self) -> None:
        try:
            self.api.TekReleaseSensor(self.serial)
        finally:
            self.api.TekDeinitializeHardware()  # leaving it claimed can need a handle power cycle


class FakeSensor:
    """Synthetic frames (a pressed patch that comes and goes) for testing the network path."""

    def __init__(self, rows: int = 28, cols: int = 50) -> None:
        self.rows, self.cols = rows, cols
        self._t0 = time.monotonic()
        yy, xx = np.mgrid[0:rows, 0:cols]
        self._blob = np.exp(-(((yy - rows / 2) / 5.0) ** 2 + ((xx - cols / 2) / 8.0) ** 2))

    def capture(self, timeout_ms: int = 100) -> np.ndarray:
        level = 0.5 * (1 - np.cos(2 * np.pi * (time.monotonic() - self._t0) / 4.0))
        return np.clip(200.0 * level * self._blob, 0, 255).astype(np.uint8)

    def close(self) -> None:
        pass


class Bridge:
    def __init__(
        self, sensor, sensor_type: str, frame_rate_hz: float, bind: str, port: int
    ) -> None:
        self.sensor = sensor
        self.hello = BridgeHello(
            sensor.rows, sensor.cols, frame_rate_hz, sensor_type, BRIDGE_VERSION
        )
        self.period_s = 1.0 / frame_rate_hz
        self.listener = socket.create_server((bind, port), reuse_port=False)
        self.listener.settimeout(0.2)
        self.port = self.listener.getsockname()[1]
        self.clients: dict[socket.socket, bool] = {}  # socket -> streaming
        #: who holds the sensor: what its CLIENT message said, its address, since when
        self.holder: dict[socket.socket, list] = {}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.t0_ns = time.perf_counter_ns()
        self.seq = 0

    def t_us(self) -> int:
        return (time.perf_counter_ns() - self.t0_ns) // 1000

    def serve_forever(self) -> None:
        threading.Thread(target=self._accept_loop, daemon=True).start()
        errors = 0
        next_t = time.monotonic()
        try:
            while not self.stop.is_set():
                next_t += self.period_s
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -1.0:
                    next_t = time.monotonic()
                # Paced by our own schedule (Python >= 3.11 sleeps with high-resolution timers on
                # Windows). Whether TekCaptureDataFrame also waits for the handle's next scan is
                # not known here: if the achieved rate is half the asked one, drop this pacing.
                cells = self.sensor.capture()
                self.seq += 1  # every capture attempt is one sensor frame: a failed one is a gap
                if cells is None:
                    errors += 1
                    if errors == MAX_CAPTURE_ERRORS:
                        self._broadcast(
                            encode_error(f"TekCaptureDataFrame failed {errors} times in a row"),
                            everyone=True,
                        )
                    continue
                errors = 0
                self._broadcast(encode_frame(self.seq, self.t_us(), cells))
        finally:
            self.stop.set()
            self.listener.close()
            with self.lock:
                for s in list(self.clients):
                    s.close()
                self.clients.clear()
                self.holder.clear()

    def _broadcast(self, msg: bytes, everyone: bool = False) -> None:
        with self.lock:
            targets = [s for s, streaming in self.clients.items() if streaming or everyone]
        for s in targets:
            try:
                s.sendall(msg)
            except OSError:
                self._drop(s)

    def _drop(self, s: socket.socket) -> None:
        with self.lock:
            self.clients.pop(s, None)
            self.holder.pop(s, None)
        s.close()

    def _accept_loop(self) -> None:
        while not self.stop.is_set():
            try:
                s, addr = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(SEND_TIMEOUT_S)
            deadline = time.monotonic() + HOLDER_GONE_WAIT_S
            while self.clients and time.monotonic() < deadline:
                time.sleep(0.01)
            with self.lock:
                held = next(iter(self.holder.values()), None) if self.clients else None
            if held is not None:  # one sensor, one session: say who has it and hang up
                who, peer, since = held
                text = f"{who} ({peer})" if who else peer
                text += ", since " + time.strftime("%H:%M", time.localtime(since))
                print(f"client {addr[0]}:{addr[1]} refused: in use by {text}", flush=True)
                try:
                    s.sendall(encode_busy(text, t_us=self.t_us()))
                except OSError:
                    pass
                s.close()
                continue
            print(f"client {addr[0]}:{addr[1]} connected", flush=True)
            try:
                s.sendall(encode_hello(self.hello, t_us=self.t_us()))
            except OSError:
                s.close()
                continue
            with self.lock:
                self.clients[s] = False
                self.holder[s] = ["", f"{addr[0]}:{addr[1]}", time.time()]
            threading.Thread(target=self._client_loop, args=(s,), daemon=True).start()

    def _client_loop(self, s: socket.socket) -> None:
        decoder = BridgeDecoder()
        while not self.stop.is_set():
            try:
                r, _, _ = select.select([s], [], [], 0.2)
                if not r:
                    continue
                data = s.recv(4096)
            except OSError:
                break
            if not data:
                break
            for m in decoder.feed(data):
                if m.type in (MSG_START, MSG_STOP):
                    with self.lock:
                        if s in self.clients:
                            self.clients[s] = m.type == MSG_START
                elif m.type == MSG_CLIENT:
                    with self.lock:
                        if s in self.holder:
                            self.holder[s][0] = m.payload.decode("utf-8", errors="replace")
        self._drop(s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Serve Tekscan frames to haptic over TCP.")
    ap.add_argument("--port", type=int, default=47001, help="TCP port (haptic.toml tekscan.port)")
    ap.add_argument("--bind", default="0.0.0.0", help="address to listen on")
    ap.add_argument("--rate", type=float, default=100.0, help="frames per second")
    ap.add_argument("--sensor-type", default="6077")
    ap.add_argument("--tekapi-dir", help="folder holding TekAPI.dll")
    ap.add_argument("--map-file", help="the sensor's map file (.mp)")
    ap.add_argument("--sensitivity", type=int, default=20, help="1..40, as I-Scan's slider")
    ap.add_argument(
        "--fake", action="store_true", help="synthetic frames, no TekAPI (network test)"
    )
    ap.add_argument("--rows", type=int, default=28, help="--fake only")
    ap.add_argument("--cols", type=int, default=50, help="--fake only")
    args = ap.parse_args(argv)
    if args.fake:
        sensor = FakeSensor(args.rows, args.cols)
    else:
        if not args.tekapi_dir or not args.map_file:
            ap.error("--tekapi-dir and --map-file are needed (or --fake)")
        sensor = TekApiSensor(
            args.tekapi_dir, args.map_file, int(1e6 / args.rate), args.sensitivity
        )
    try:
        bridge = Bridge(sensor, args.sensor_type, args.rate, args.bind, args.port)
        print(
            f"serving {sensor.rows}x{sensor.cols} frames at {args.rate:g} Hz on {args.bind}:{bridge.port}",
            flush=True,
        )
        bridge.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        sensor.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
