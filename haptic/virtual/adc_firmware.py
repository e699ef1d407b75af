"""The ADC board's real firmware, run in simavr, served to the virtual rig like the Python twin.

``firmware_notes/adc_firmware/adc_firmware.ino`` is built for the Uno (ATmega328P) by
``make -C firmware_notes/adc_firmware``, which also builds the harness ``build/adc_sim``
(``sim/adc_sim.c``): simavr running that ELF with UART0 on a pty. :class:`FirmwareAdcBoard`
starts the harness and, from a thread, turns the plant's distal angles into the millivolts
on A0/A1 (through the inverse calibration and the 5 V reference) and writes them to the
harness's stdin as ``set CH MV`` lines, so what the host reads is the plant as the firmware
digitised it. The board has 10 bits; the rig's calibration, written for the 12-bit SAMD
board, is rescaled to 10 bits and published in the endpoint, as a lab would recalibrate
after flashing an Uno.

Faults (``adc.NAME[=VALUE][@AFTER_S]``) are those of the twin that are about the line or the
wiring, not the firmware (:data:`KNOWN_FAULTS`); the firmware's own frame loss happens for
real above what 115200 baud carries (about 700 Hz).
"""

from __future__ import annotations

import dataclasses
import json
import os
import select
import shutil
import subprocess
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

from ..config import AdcConfig, ChannelCalibration, RigConfig
from ..drivers.potentiometer import deg_to_counts
from ..errors import DeviceError
from .faults import FaultSpec, faults_for
from .plant import Plant

DEVICE = "adc"
FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware_notes" / "adc_firmware"
ELF = FIRMWARE_DIR / "build" / "adc_firmware.elf"
HARNESS = FIRMWARE_DIR / "build" / "adc_sim"
ARDUINO_DIR = Path("/usr/share/arduino/hardware/arduino/avr")
RESOLUTION_BITS = 10
FULL_SCALE = (1 << RESOLUTION_BITS) - 1
VREF_MV = 5000.0
SOURCE_BITS = 12  #: the resolution the rig's default calibration is written for
KNOWN_FAULTS = {
    "garbage": "=P random bytes on the line before a frame with probability P",
    "crc": "=P a frame corrupted on the line (fails its CRC) with probability P",
    "stall": "[@T] the CPU freezes T s (simulated) after the first START (no @: at START)",
    "disconnect": "[@T] the port closes T s (simulated) after the first START, like a pulled cable",
    "stuck": "=CH channel CH held at the 5 V rail, like a wire off",
    "mute": " the CPU never runs (firmware not flashed)",
}
#: what the build needs, as (Debian package, file it provides)
REQUIREMENTS = (
    ("gcc-avr", "avr-gcc"),
    ("avr-libc", "/usr/lib/avr/include/avr/io.h"),
    ("arduino-core-avr", str(ARDUINO_DIR / "cores" / "arduino" / "Arduino.h")),
    ("simavr", "/usr/lib/x86_64-linux-gnu/libsimavr.so.1"),
    ("libsimavr-dev", "/usr/include/simavr/sim_avr.h"),
    ("libelf-dev", "/usr/include/libelf.h"),
    ("make", "make"),
)
_UPDATE_S = (
    0.005  #: how often the plant's angles are turned into voltages (the board samples at 200 Hz)
)
_START_TIMEOUT_S = 10.0


def missing_packages() -> list[str]:
    """The Debian packages whose files the firmware build and the harness need and lack."""
    out = []
    for pkg, path in REQUIREMENTS:
        if "/" in path:
            if pkg == "simavr":  # the library's directory differs by architecture
                if not list(Path("/usr/lib").glob("**/libsimavr.so*")):
                    out.append(pkg)
                continue
            if not Path(path).exists():
                out.append(pkg)
        elif shutil.which(path) is None:
            out.append(pkg)
    return out


def build(quiet: bool = True) -> tuple[Path, Path]:
    """Build (or bring up to date) the firmware ELF and the harness; their paths.

    A DeviceError names the missing Debian packages, or the last line make printed.
    """
    missing = missing_packages()
    if missing:
        raise DeviceError(
            "cannot build the simulated ADC firmware: missing " + ", ".join(missing),
            hint="sudo apt-get install gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev "
            "libelf-dev pkg-config",
        )
    proc = subprocess.run(["make", "-C", str(FIRMWARE_DIR), "-s"], capture_output=True, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        raise DeviceError(
            f"make -C {FIRMWARE_DIR} failed: {lines[-1] if lines else proc.returncode}",
            hint="run that make by hand to see the whole error",
        )
    return ELF, HARNESS


def board_calibration(cal: ChannelCalibration) -> ChannelCalibration:
    """``cal`` as a 10-bit board reads it: unchanged if it fits 10 bits, else rescaled from 12."""
    if max(cal.counts_a, cal.counts_b) <= FULL_SCALE:
        return cal
    k = (1 << RESOLUTION_BITS) / (1 << SOURCE_BITS)
    return dataclasses.replace(cal, counts_a=cal.counts_a * k, counts_b=cal.counts_b * k)


def counts_to_mv(counts: float) -> float:
    """The input voltage the ATmega's ADC (floor(V x 1023 / VREF)) reads as ``counts``, rounded."""
    return min(max((counts + 0.5) * VREF_MV / FULL_SCALE, 0.0), VREF_MV)


class FirmwareAdcBoard:
    """The simulated firmware as a virtual device: ``start()`` gives the pty, ``stop()`` ends it."""

    name = DEVICE

    def __init__(
        self,
        plant: Plant | None,
        calibration: Sequence[ChannelCalibration] = (ChannelCalibration(), ChannelCalibration()),
        faults: Iterable[FaultSpec] = (),
        *,
        baudrate: int = 115200,
        seed: int | None = None,
        elf: str | os.PathLike | None = None,
        harness: str | os.PathLike | None = None,
        trace: str | os.PathLike | None = None,
        throttle: bool = True,
        initial_counts: Sequence[float] | None = None,
    ) -> None:
        self.plant = plant
        self.calibration = tuple(board_calibration(c) for c in calibration)
        self.faults = faults_for(DEVICE, list(faults), KNOWN_FAULTS)
        self.baudrate = baudrate
        self.seed = seed
        self.elf = Path(elf) if elf is not None else None
        self.harness = Path(harness) if harness is not None else None
        self.trace = trace
        self.throttle = throttle
        self.initial_counts = tuple(initial_counts) if initial_counts is not None else None
        self.port: str | None = None
        self.proc: subprocess.Popen | None = None
        self.sim_stats: dict | None = None  #: the harness's last stderr line, after stop()
        self._stderr: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @classmethod
    def from_config(
        cls,
        plant: Plant | None,
        cfg: RigConfig | AdcConfig,
        faults: Iterable[FaultSpec] = (),
        **kwargs,
    ) -> FirmwareAdcBoard:
        adc = cfg.adc if isinstance(cfg, RigConfig) else cfg
        return cls(plant, (adc.left, adc.right), faults, baudrate=adc.baudrate, **kwargs)

    def command(self) -> list[str]:
        elf = self.elf or ELF
        harness = self.harness or HARNESS
        cmd = [str(harness), "--elf", str(elf), "--stdin-control", "--parent-pid", str(os.getpid())]
        if not self.throttle:
            cmd.append("--no-throttle")
        if self.seed is not None:
            cmd += ["--seed", str(self.seed)]
        if self.trace is not None:
            cmd += ["--trace", str(self.trace)]
        for ch, c in enumerate(self.initial_counts or ()):  # on the pins before the CPU starts
            cmd += ["--set", f"{ch}={counts_to_mv(c):.1f}"]
        flags = {
            "garbage": "--garbage",
            "crc": "--crc",
            "stall": "--stall-after",
            "disconnect": "--disconnect-after",
        }
        for f in self.faults:
            if f.name in ("garbage", "crc"):
                cmd += [flags[f.name], f"{f.value or 0.0:g}"]
            elif f.name in ("stall", "disconnect"):
                cmd += [flags[f.name], f"{f.after_s or 0.0:g}"]
            elif f.name == "mute":
                cmd.append("--mute")
        return cmd

    def endpoint(self) -> dict:
        """What ``haptic rig virtual`` prints: the port, and the calibration for 10 bits."""
        left, right = self.calibration[:2]
        return {
            "port": self.port,
            "baudrate": self.baudrate,
            "board": "firmware",
            "resolution_bits": RESOLUTION_BITS,
            "calibration": {"left": dataclasses.asdict(left), "right": dataclasses.asdict(right)},
        }

    def start(self) -> dict:
        if self.proc is not None:
            return self.endpoint()
        elf, harness = self.elf or ELF, self.harness or HARNESS
        for path in (elf, harness):
            if not Path(path).exists():
                raise DeviceError(
                    f"the simulated ADC firmware is not built: no {path}",
                    hint=f"run 'make -C {FIRMWARE_DIR}' (Debian packages gcc-avr avr-libc "
                    "arduino-core-avr simavr libsimavr-dev libelf-dev)",
                )
        # Same process group as this one: the virtual rig's killpg takes the harness too.
        self.proc = subprocess.Popen(
            self.command(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        line = self._first_line()
        try:
            self.port = json.loads(line)["port"]
        except (json.JSONDecodeError, KeyError, TypeError):
            self.stop()
            tail = self._stderr[-1] if self._stderr else line[:200]
            raise DeviceError(
                f"the ADC firmware simulator did not start: {tail.removeprefix('error: ')}",
                hint=f"run {harness} by hand to see why",
            ) from None
        self._spawn(self._drain_stderr)
        for f in self.faults:
            if f.name == "stuck":
                self.send(f"hold {int(f.value or 0)} {VREF_MV:.0f}")
        if self.plant is not None:
            self._push_angles(force=True)
            self._spawn(self._feed)
        return self.endpoint()

    def send(self, line: str) -> None:
        """One control line to the harness (``set 0 1000``, ``ramp 1 0 5000 2``, ``stall`` ...)."""
        proc = self.proc
        if proc is None or proc.stdin is None:
            raise DeviceError("the ADC firmware simulator is not running")
        with self._lock:
            try:
                proc.stdin.write((line.strip() + "\n").encode())
                proc.stdin.flush()
            except (BrokenPipeError, ValueError, OSError):
                raise DeviceError("the ADC firmware simulator has exited") from None

    def set_mv(self, channel: int, mv: float) -> None:
        self.send(f"set {int(channel)} {mv:.1f}")

    def set_counts(self, channel: int, counts: float) -> None:
        """Drive ``channel`` with the voltage the ADC reads as ``counts``."""
        self.set_mv(channel, counts_to_mv(counts))

    def stop(self) -> None:
        self._stop.set()
        proc, self.proc = self.proc, None
        if proc is not None:
            try:
                if proc.stdin is not None:
                    proc.stdin.close()  # EOF: the harness stops and reports
            except OSError:
                pass
            try:
                proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(timeout=2)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        for t in self._threads:
            t.join(timeout=2)
        self._threads.clear()
        if proc is not None and proc.stdout is not None:
            proc.stdout.close()
        for ln in reversed(self._stderr):
            if ln.startswith("{"):
                try:
                    self.sim_stats = json.loads(ln)
                except json.JSONDecodeError:
                    pass
                break

    close = stop

    def __enter__(self) -> FirmwareAdcBoard:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- internals -------------------------------------------------------------------

    def _spawn(self, target) -> None:
        t = threading.Thread(target=target, name=f"firmware-adc-{target.__name__}", daemon=True)
        t.start()
        self._threads.append(t)

    def _first_line(self) -> str:
        assert (
            self.proc is not None and self.proc.stdout is not None and self.proc.stderr is not None
        )
        deadline = time.monotonic() + _START_TIMEOUT_S
        fd = self.proc.stdout.fileno()
        buf = b""
        while b"\n" not in buf and time.monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], 0.2)
            if r:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                buf += chunk
        if b"\n" not in buf:
            try:
                self.proc.wait(timeout=1)
                self._stderr.extend(self.proc.stderr.read().decode(errors="replace").splitlines())
            except subprocess.TimeoutExpired:
                pass
        return buf.split(b"\n", 1)[0].decode(errors="replace")

    def _drain_stderr(self) -> None:
        proc = self.proc
        if proc is None or proc.stderr is None:
            return
        for raw in proc.stderr:
            self._stderr.append(raw.decode(errors="replace").rstrip("\n"))
            del self._stderr[:-20]

    _last_mv: tuple[int, ...] = ()

    def _push_angles(self, force: bool = False) -> None:
        assert self.plant is not None
        angles = self.plant.distal_deg()
        mv = tuple(
            round(counts_to_mv(float(deg_to_counts(a, c))), 1)
            for a, c in zip(angles, self.calibration, strict=False)
        )
        if force or mv != self._last_mv:
            self._last_mv = mv
            for ch, v in enumerate(mv):
                self.send(f"set {ch} {v:.1f}")

    def _feed(self) -> None:
        while not self._stop.wait(_UPDATE_S):
            try:
                self._push_angles()
            except DeviceError:
                return


def firmware_adc(plant: Plant, faults: list[FaultSpec], config: RigConfig) -> FirmwareAdcBoard:
    """The factory that the virtual rig uses for ``--adc firmware``."""
    return FirmwareAdcBoard.from_config(plant, config, faults)
