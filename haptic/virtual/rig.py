"""The virtual rig: one process that serves every virtual device over its real transport.

``serve()`` runs in that process: it builds one plant, starts every registered device
(each serves its endpoint from its own threads), prints ONE JSON line naming the
endpoints, e.g. ``{"servos": {"port": "/dev/pts/5", "baudrate": 1000000, "ids": [1, 2]}}``,
and runs until SIGINT or SIGTERM. :class:`VirtualRig` starts that process for tests and
``haptic collect --virtual``; it must be a separate process because the dynamixel-sdk
busy-waits for replies and would starve an emulator thread in the client's process.

Run it by hand with ``python -m haptic.virtual.rig [--object NAME] [--seed N] [--fault SPEC]``
or ``haptic rig virtual``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Protocol

from ..config import RigConfig, load_config, with_overrides
from ..errors import DeviceError, HapticError, UsageError
from ..text import one_line
from .faults import FaultSpec, check_devices, parse_fault
from .plant import Plant


class VirtualDevice(Protocol):
    name: str  #: key in the endpoints JSON: "servos", "adc", "tekscan"

    def start(self) -> dict:
        """Open the endpoint, start serving (threads), return what a client needs to connect."""

    def stop(self) -> None: ...


DeviceFactory = Callable[[Plant, list[FaultSpec], RigConfig], VirtualDevice]


def _servos(plant: Plant, faults: list[FaultSpec], config: RigConfig) -> VirtualDevice:
    from .servo_emulator import ServoBusEmulator

    return ServoBusEmulator(plant, faults, config)


def _factory_servos(plant: Plant, faults: list[FaultSpec], config: RigConfig) -> VirtualDevice:
    from .servo_emulator import ServoBusEmulator

    return ServoBusEmulator(plant, faults, config, factory=True)


# ---- registered devices: one line each (engineers B: "adc", C: "tekscan") ------------------
DEVICE_FACTORIES: dict[str, DeviceFactory] = {
    "servos": _servos,
    "adc": lambda *args: __import__(
        "haptic.virtual.adc_board", fromlist=["virtual_adc"]
    ).virtual_adc(*args),
    "tekscan": lambda *args: __import__(
        "haptic.virtual.tekscan_bridge", fromlist=["make_virtual_bridge"]
    ).make_virtual_bridge(*args),
}
# ---- end of registered devices ------------------------------------------------------------

#: which board serves "adc": the Python twin, or the real firmware in simavr (adc_firmware.py)
ADC_BOARDS: dict[str, DeviceFactory] = {
    "twin": DEVICE_FACTORIES["adc"],
    "firmware": lambda *args: __import__(
        "haptic.virtual.adc_firmware", fromlist=["firmware_adc"]
    ).firmware_adc(*args),
}


def _factories(adc: str) -> dict[str, DeviceFactory]:
    if adc not in ADC_BOARDS:
        raise UsageError(
            f"unknown ADC board {adc!r}", hint="choose one of: " + ", ".join(ADC_BOARDS)
        )
    return {**DEVICE_FACTORIES, "adc": ADC_BOARDS[adc]}


def known_faults() -> dict[str, dict[str, str]]:
    """Every injectable fault: device -> fault name -> what it does (for ``haptic rig faults``)."""
    from .adc_board import KNOWN_FAULTS as adc
    from .servo_emulator import SERVO_FAULTS as servos
    from .tekscan_bridge import KNOWN_FAULTS as tekscan

    return {"servos": dict(servos), "adc": dict(adc), "tekscan": dict(tekscan)}


def make_plant(object_name: str | None, seed: int | None) -> Plant:
    """The physics behind every device of the rig: the virtual gripper holding ``object_name``
    (default ``sponge``); an unknown name is a UsageError listing the catalog."""
    from .catalog import get_object
    from .gripper import VirtualGripper

    return VirtualGripper(get_object(object_name or "sponge"), seed=seed)


#: ``plant="simple"``: free fingers, first-order motors, no object (the servo bus's own tests);
#: ``plant="bench"``: the same motors with no end stops, servos on a bench (any client's tests)
PLANT_KINDS = ("gripper", "simple", "bench")
#: ``servos="factory"``: both servos as they leave the factory (ID 1, 57600 bit/s)
SERVO_KINDS = ("configured", "factory")


def _build_plant(kind: str, object_name: str | None, seed: int | None) -> Plant:
    if kind not in PLANT_KINDS:
        raise UsageError(f"unknown plant {kind!r}", hint="choose one of: " + ", ".join(PLANT_KINDS))
    if kind == "simple":
        from .simple_plant import SimpleMotorPlant

        return SimpleMotorPlant(seed=seed)
    if kind == "bench":
        from .simple_plant import SimpleMotorPlant

        return SimpleMotorPlant(seed=seed, travel_deg=(-1e9, 1e9))
    return make_plant(object_name, seed)


def endpoint_overrides(endpoints: dict) -> dict[str, dict]:
    """Config values (section -> key -> value) that point each device at the rig's endpoint."""
    out: dict[str, dict] = {}
    if "servos" in endpoints:
        e = endpoints["servos"]
        out["servos"] = {
            "port": e["port"],
            **({"baudrate": e["baudrate"]} if "baudrate" in e else {}),
        }
    if "adc" in endpoints:
        e = endpoints["adc"]
        out["adc"] = {"port": e["port"], **({"baudrate": e["baudrate"]} if "baudrate" in e else {})}
        if "calibration" in e:  # a board with another resolution publishes the calibration it needs
            from ..config import ChannelCalibration

            out["adc"].update(
                {side: ChannelCalibration(**e["calibration"][side]) for side in ("left", "right")}
            )
    if "tekscan" in endpoints:
        e = endpoints["tekscan"]
        out["tekscan"] = {"host": e.get("host", "127.0.0.1"), "port": e["port"]}
    return out


def serve(
    object_name: str | None = None,
    seed: int | None = None,
    faults: list[str] | tuple = (),
    config: RigConfig | None = None,
    plant: str = "gripper",
    parent_pid: int | None = None,
    adc: str = "twin",
    servos: str = "configured",
) -> int:
    """Serve the virtual rig in this process until SIGINT/SIGTERM; 0 on a clean stop.

    With ``parent_pid``, also stop when that process is gone (re-parented away from it), so a
    ``haptic collect --virtual`` killed with SIGKILL leaves no virtual rig behind.
    ``adc="firmware"`` serves the ADC board's real firmware in simavr instead of the twin.
    """
    cfg = config if config is not None else RigConfig()
    specs = [parse_fault(f) if isinstance(f, str) else f for f in faults]
    factories = _factories(adc)
    if servos not in SERVO_KINDS:
        raise UsageError(
            f"unknown servos {servos!r}", hint="choose one of: " + ", ".join(SERVO_KINDS)
        )
    if servos == "factory":
        factories["servos"] = _factory_servos
    check_devices(specs, set(factories))
    plant_obj = _build_plant(plant, object_name, seed)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    devices: list[VirtualDevice] = []
    try:
        # build every device first, so a bad fault spec fails before anything is served
        built = [factory(plant_obj, specs, cfg) for factory in factories.values()]
        endpoints = {}
        for dev in built:
            endpoints[dev.name] = dev.start()
            devices.append(dev)
        if servos == "factory":
            # SIGUSR1 plugs in the next servo waiting to join the bus
            previous[signal.SIGUSR1] = signal.signal(
                signal.SIGUSR1,
                lambda *_: [d.connect_next() for d in devices if hasattr(d, "connect_next")],
            )
        sys.stdout.write(json.dumps(endpoints) + "\n")
        sys.stdout.flush()
        while not stop.wait(0.2):
            if parent_pid is not None and os.getppid() != parent_pid:
                break
    finally:
        for dev in reversed(devices):
            try:
                dev.stop()
            except Exception as exc:  # a device failing to stop must not keep the others up
                print(f"warning: stopping virtual {dev.name}: {one_line(exc)}", file=sys.stderr)
        for s, h in previous.items():
            signal.signal(s, h)
    return 0


class VirtualRig:
    """The virtual rig in a subprocess, as a context manager.

    >>> with VirtualRig(faults=["servos.drop_reply=0.1"]) as rig:   # doctest: +SKIP
    ...     cfg = rig.config()            # servos.port etc. point at the rig
    """

    def __init__(
        self,
        object_name: str | None = None,
        seed: int | None = None,
        faults: list[str] | tuple = (),
        startup_timeout_s: float = 120,
        config_path: str | os.PathLike | None = None,
        plant: str = "gripper",
        adc: str = "twin",
        servos: str = "configured",
    ) -> None:
        self.servos = servos
        self.object_name = object_name
        self.seed = seed
        self.faults = [str(f) for f in faults]
        for f in self.faults:
            parse_fault(f)  # a malformed spec is the caller's error, raised here and now
        self.startup_timeout_s = startup_timeout_s
        self.config_path = config_path
        self.plant = plant
        _factories(adc)  # an unknown board is the caller's error, raised here and now
        self.adc = adc
        self.endpoints: dict = {}
        self.proc: subprocess.Popen | None = None

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "haptic.virtual.rig", "--parent-pid", str(os.getpid())]
        if self.object_name is not None:
            cmd += ["--object", self.object_name]
        if self.seed is not None:
            cmd += ["--seed", str(self.seed)]
        for f in self.faults:
            cmd += ["--fault", f]
        if self.plant != "gripper":
            cmd += ["--plant", self.plant]
        if self.config_path is not None:
            cmd += ["--config", str(self.config_path)]
        if self.adc != "twin":
            cmd += ["--adc", self.adc]
        if self.servos != "configured":
            cmd += ["--servos", self.servos]
        return cmd

    def __enter__(self) -> VirtualRig:
        if (
            self.adc == "firmware"
        ):  # built here, not in the rig, so the build is not timed as start-up
            from .adc_firmware import build

            build()
        self.proc = subprocess.Popen(
            self.command(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
        )
        # drain stderr all along (a full pipe would block the rig), keeping the last lines
        self.stderr_tail: collections.deque[str] = collections.deque(maxlen=50)
        self._stderr_thread = threading.Thread(target=self._drain_stderr, daemon=True)
        self._stderr_thread.start()
        line = self._first_line()
        try:
            self.endpoints = json.loads(line)
        except json.JSONDecodeError:
            self._kill()
            raise DeviceError(
                f"virtual rig printed {line[:200]!r} instead of its endpoints"
            ) from None
        return self

    def _drain_stderr(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for raw in self.proc.stderr:
            self.stderr_tail.append(raw.decode(errors="replace").rstrip("\n"))

    def _first_line(self) -> str:
        assert self.proc is not None and self.proc.stdout is not None
        deadline = time.monotonic() + self.startup_timeout_s
        fd = self.proc.stdout.fileno()
        buf = b""
        while b"\n" not in buf:
            left = deadline - time.monotonic()
            if left <= 0:
                self._kill()
                raise DeviceError(
                    f"virtual rig did not start within {self.startup_timeout_s:g} s",
                    hint="run 'haptic rig virtual' by hand to see why",
                )
            r, _, _ = select.select([fd], [], [], min(left, 0.5))
            if r:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                buf += chunk
        if b"\n" not in buf:
            self.proc.wait(timeout=5)
            self._stderr_thread.join(timeout=5)
            lines = [ln for ln in self.stderr_tail if ln.strip()]
            msg = lines[-1] if lines else f"exit code {self.proc.returncode}"
            msg = msg.removeprefix("error: ")
            cls = UsageError if self.proc.returncode == UsageError.exit_code else DeviceError
            raise cls(f"virtual rig failed to start: {msg}")
        return buf.split(b"\n", 1)[0].decode()

    def config(self, base: RigConfig | None = None) -> RigConfig:
        """``base`` (default: all defaults) with the device endpoints replaced by the rig's."""
        cfg = base if base is not None else RigConfig()
        return with_overrides(cfg, "virtual rig", **endpoint_overrides(self.endpoints))

    def _kill(self) -> None:
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()

    def __exit__(self, *exc) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._kill()
        self._stderr_thread.join(timeout=5)
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m haptic.virtual.rig", description="Serve the virtual rig."
    )
    ap.add_argument("--object", dest="object_name", default=None)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--fault", action="append", default=[])
    ap.add_argument("--config", default=None)
    ap.add_argument("--plant", default="gripper", choices=PLANT_KINDS)
    ap.add_argument("--parent-pid", type=int, default=None, help="stop when this process is gone")
    ap.add_argument(
        "--adc", default="twin", choices=sorted(ADC_BOARDS), help="which board serves the ADC"
    )
    ap.add_argument("--servos", default="configured", choices=SERVO_KINDS)
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config) if args.config else RigConfig()
        return serve(
            args.object_name,
            args.seed,
            args.fault,
            cfg,
            plant=args.plant,
            parent_pid=args.parent_pid,
            adc=args.adc,
            servos=args.servos,
        )
    except HapticError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr, flush=True)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())


_endpoints_overrides = endpoint_overrides  # the old private name, used by tests
