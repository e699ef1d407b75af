"""Is every device of the rig working? The checks behind ``haptic rig check``.

:func:`check_rig` opens each device of a :class:`~haptic.config.RigConfig` in turn (servo
bus, ADC board, Tekscan bridge), looks at what it reports and at a second of its stream,
and returns one :class:`CheckResult` per check: pass, warn or fail, the value seen, and for
anything short of a pass what to do. It never raises for a device fault (that is a failed
check); ``haptic collect`` runs it before the first grasp.

Every threshold is in :data:`LIMITS`, with the reason for it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from .. import devices
from ..config import RigConfig
from ..errors import DeviceInUseError, HapticError
from .streams import ADC, TEKSCAN, StreamAdapter

Status = Literal["pass", "warn", "fail"]
PASS: Status = "pass"
WARN: Status = "warn"
FAIL: Status = "fail"

LIMITS = {
    # XL430-W250 e-manual: operating voltage 6.5 to 12.0 V, 11.1 V recommended; below ~9 V
    # the stall torque (and so the squeeze) is visibly weaker than the paper's.
    "servo_voltage_fail_v": (6.5, 12.0),
    "servo_voltage_warn_low_v": 9.0,
    # Temperature Limit register default 72 C: the servo shuts down there.
    "servo_temperature_warn_c": 60.0,
    "servo_temperature_fail_c": 70.0,
    # USB-serial latency timer above 1 ms caps the servo loop at about 1000 / (2 x ms) Hz.
    "latency_timer_ms": 1,
    # Achieved stream rate relative to the rate asked (ADC) or announced (Tekscan).
    "rate_pass_frac": 0.05,
    "rate_warn_frac": 0.20,
    # Share of frames lost (sequence gaps) over the check.
    "lost_warn_frac": 0.0,
    "lost_fail_frac": 0.02,
    # Distal joint angle outside this range: the calibration is likely wrong.
    "distal_range_deg": (-30.0, 150.0),
    # Sensels at 255 in every frame of an unloaded check: a short in the sensor or its cable.
    "saturated_warn": 1,
    "saturated_fail": 10,
    # Mean raw value of a sensel's neighbours that means "inside a contact": sensor noise
    # stays below ~10 raw, a press is far above. (An unloaded sensor's fixed pattern has a few
    # hotter sensels: the virtual one's reach ~60 raw, which is why a patch is asked for too.)
    "dead_neighbour_mean_raw": 20.0,
    # Of a sensel's 8 neighbours, this many pressed make it "inside a contact patch": a dead
    # column or row in a patch keeps 4 even on the patch's edge (its two neighbours in the row,
    # or column, and the two beyond them), a lone hot sensel of an unloaded sensor gives 1 or 2.
    "dead_patch_neighbours": 4,
}

HINT_ADC_WIRE = (
    "a wire is off or the wiper is broken: check that potentiometer's three wires "
    "(firmware_notes/adc_firmware/README.md)"
)
CHANNELS = (("theta_2l", "A0", "left"), ("theta_2r", "A1", "right"))


@dataclass(frozen=True)
class CheckResult:
    device: str  #: "servos", "servo 1", "adc", "tekscan"
    check: str
    status: Status
    value: str
    hint: str = ""  #: what to do; empty for a pass

    def to_dict(self) -> dict:
        return asdict(self)


def passed(results: list[CheckResult]) -> bool:
    """True when no check failed (warnings allowed)."""
    return all(r.status != FAIL for r in results)


def check_rig(
    cfg: RigConfig,
    *,
    stream_s: float = 1.0,
    not_served: set[str] | frozenset = frozenset(),
    progress: Callable[[str], None] | None = None,
) -> list[CheckResult]:
    """Every check of every device of ``cfg``, in the order servos, ADC, Tekscan.

    ``not_served``: devices ("servos", "adc", "tekscan") that a virtual rig does not emulate;
    each gets one warning instead of checks against whatever the base config names.
    """
    steps: list[tuple[str, Callable[[], list[CheckResult]]]] = [
        ("servos", lambda: check_servos(cfg)),
        ("adc", lambda: check_adc(cfg, stream_s=stream_s)),
        ("tekscan", lambda: check_tekscan(cfg, stream_s=stream_s)),
    ]
    out: list[CheckResult] = []
    for name, run in steps:
        if name in not_served:
            out.append(
                CheckResult(
                    name,
                    "served",
                    WARN,
                    "not emulated by this virtual rig",
                    "nothing to check here: this virtual rig has no such device",
                )
            )
            continue
        if progress is not None:
            progress(name)
        out += run()
    return out


def _error_result(device: str, check: str, exc: HapticError, default_hint: str) -> CheckResult:
    if isinstance(exc, DeviceInUseError):  # nothing was sent: what the device is like is unknown
        return CheckResult(device, "in use", FAIL, exc.message, exc.hint or "")
    return CheckResult(device, check, FAIL, exc.message, exc.hint or default_hint)


def _rate_status(achieved: float, expected: float) -> Status:
    off = abs(achieved - expected) / expected
    if off <= LIMITS["rate_pass_frac"]:
        return PASS
    return WARN if off <= LIMITS["rate_warn_frac"] else FAIL


def _lost_status(lost: int, total: int) -> Status:
    frac = lost / total if total else 0.0
    if frac <= LIMITS["lost_warn_frac"]:
        return PASS
    return WARN if frac < LIMITS["lost_fail_frac"] else FAIL


# -- servos ----------------------------------------------------------------------------------


def check_servos(cfg: RigConfig) -> list[CheckResult]:
    from ..drivers import dxl_registers as reg

    sc = cfg.servos
    if sc.port is None:
        return [
            CheckResult(
                "servos",
                "configured",
                FAIL,
                "servos.port is not set",
                'set port = "/dev/ttyUSB0" under [servos] in haptic.toml ("haptic config init")',
            )
        ]
    try:
        bus = devices.make("servos", cfg)
    except HapticError as exc:
        return [_error_result("servos", "configured", exc, "check servos.port in haptic.toml")]
    out: list[CheckResult] = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the latency timer is reported as a check below
            infos = bus.open()
    except HapticError as exc:
        servo_id = getattr(exc, "servo_id", None)
        if servo_id is None:
            # the port itself failed (absent, in use, not a serial port): its own advice, as
            # no servo was asked anything
            return [_error_result("servos", "open", exc, "check servos.port in haptic.toml")]
        device = f"servo {servo_id}"
        hint = "check the servo power (11.1 V), servos.baudrate and the ids"
        return [
            CheckResult(
                device, "ping", FAIL, exc.message, f"{hint} ({exc.hint})" if exc.hint else hint
            )
        ]
    try:
        ms = bus.latency_timer_ms()
        if ms is None:
            out.append(
                CheckResult("servos", "latency timer", PASS, "n/a (not a USB-serial adapter)")
            )
        elif ms <= LIMITS["latency_timer_ms"]:
            out.append(CheckResult("servos", "latency timer", PASS, f"{ms} ms"))
        else:
            hint = bus.warnings[0] if bus.warnings else "set the adapter's latency timer to 1 ms"
            out.append(
                CheckResult(
                    "servos",
                    "latency timer",
                    WARN,
                    f"{ms} ms (caps the loop at ~{1000 / (2 * ms):.0f} Hz)",
                    hint,
                )
            )
        for info in infos:
            out += _servo_results(info, reg)
    finally:
        bus.close()
    return out


def _servo_results(info, reg) -> list[CheckResult]:
    dev = f"servo {info.servo_id}"
    out = [
        CheckResult(dev, "ping", PASS, "answers"),
        CheckResult(dev, "model", PASS, f"XL430-W250 ({info.model_number})"),
        CheckResult(dev, "firmware", PASS, f"v{info.firmware_version}"),
    ]
    v = info.input_voltage_v
    lo, hi = LIMITS["servo_voltage_fail_v"]
    if not lo <= v <= hi:
        out.append(
            CheckResult(
                dev,
                "input voltage",
                FAIL,
                f"{v:.1f} V",
                f"the XL430-W250 runs on {lo} to {hi} V: check the supply (11.1 V recommended)",
            )
        )
    elif v < LIMITS["servo_voltage_warn_low_v"]:
        out.append(
            CheckResult(
                dev,
                "input voltage",
                WARN,
                f"{v:.1f} V",
                "low supply: the squeeze will be weaker than at 11.1 V; check the supply",
            )
        )
    else:
        out.append(CheckResult(dev, "input voltage", PASS, f"{v:.1f} V"))
    t = info.temperature_c
    if t >= LIMITS["servo_temperature_fail_c"]:
        out.append(
            CheckResult(
                dev,
                "temperature",
                FAIL,
                f"{t:.0f} C",
                "the servo is about to shut down (limit 72 C): let it cool down",
            )
        )
    elif t >= LIMITS["servo_temperature_warn_c"]:
        out.append(
            CheckResult(dev, "temperature", WARN, f"{t:.0f} C", "running hot: pause between grasps")
        )
    else:
        out.append(CheckResult(dev, "temperature", PASS, f"{t:.0f} C"))
    hw = info.hardware_error_status
    if hw:
        out.append(
            CheckResult(
                dev,
                "hardware error",
                FAIL,
                f"{', '.join(reg.hardware_error_names(hw))} (0x{hw:02x})",
                "the servo latched a fault: fix its cause, then power-cycle or reboot the servo",
            )
        )
    else:
        out.append(CheckResult(dev, "hardware error", PASS, "none"))
    return out


# -- ADC board -------------------------------------------------------------------------------


def check_adc(cfg: RigConfig, *, stream_s: float = 1.0) -> list[CheckResult]:
    ac = cfg.adc
    if ac.port is None:
        return [
            CheckResult(
                "adc",
                "configured",
                FAIL,
                "adc.port is not set",
                'set port = "/dev/ttyACM0" under [adc] in haptic.toml ("haptic config init")',
            )
        ]
    try:
        board = devices.make("adc", cfg)
        info = board.open()
    except HapticError as exc:
        return [
            _error_result(
                "adc",
                "identify",
                exc,
                "flash firmware_notes/adc_firmware/adc_firmware.ino; check adc.port and adc.baudrate",
            )
        ]
    out = [
        CheckResult(
            "adc",
            "identify",
            PASS,
            f"firmware {info.firmware_version}, {info.channels} channels, {info.resolution_bits} bit",
        )
    ]
    stream = StreamAdapter(ADC, board, timeout_s=ac.timeout_s)
    try:
        samples, stream_error = stream.watch(stream_s)
    finally:
        board.close()

    if stream_error is not None:
        out.append(
            _error_result(
                "adc", "stream", stream_error, "check the USB cable and the board's power"
            )
        )
    n = len(samples)
    achieved = stream.achieved_hz(samples)
    if achieved is not None:
        status = _rate_status(achieved, ac.rate_hz)
        out.append(
            CheckResult(
                "adc",
                "rate",
                status,
                f"{achieved:.0f} Hz of {ac.rate_hz:g} Hz asked ({n} frames)",
                ""
                if status == PASS
                else "frames are late or lost: check the USB cable, adc.baudrate (115200 carries ~700 frames/s) "
                "and adc.rate_hz",
            )
        )
        s = board.stats
        total = n + s.dropped
        status = _lost_status(s.dropped, total)
        if status == PASS and (s.crc_errors or s.garbage_bytes):
            status = WARN
        if status == PASS:
            hint = ""
        elif s.crc_errors or s.garbage_bytes:
            hint = "noise on the serial line: use a shorter or shielded USB cable, away from the servo power leads"
        else:  # gaps without corruption: frames were never sent, or not read in time
            hint = (
                "frames lost without corruption: lower adc.rate_hz or raise adc.baudrate, "
                "and check that the host is not overloaded"
            )
        out.append(
            CheckResult(
                "adc",
                "link",
                status,
                f"{s.dropped} of {total} frames lost, {s.crc_errors} CRC errors, {s.garbage_bytes} garbage bytes",
                hint,
            )
        )
    elif stream_error is None:
        out.append(
            CheckResult(
                "adc",
                "rate",
                FAIL,
                f"{n} frames in {stream_s:g} s",
                "the board identifies but does not stream: reflash the firmware",
            )
        )
    if samples:
        stuck = board.stuck_channels(samples)
        lo, hi = LIMITS["distal_range_deg"]
        for ch, (joint, pin, side) in enumerate(CHANNELS):
            counts = int(samples[-1].counts[ch])
            angle = float(samples[-1].angle_deg[ch])
            value = f"{angle:.1f} deg ({counts} counts)"
            if ch in stuck:
                out.append(
                    CheckResult(
                        "adc",
                        f"{joint} ({pin})",
                        FAIL,
                        f"stuck at the rail: {counts} counts",
                        HINT_ADC_WIRE,
                    )
                )
            elif not lo <= angle <= hi:
                out.append(
                    CheckResult(
                        "adc",
                        f"{joint} ({pin})",
                        WARN,
                        value,
                        f"outside {lo:g}..{hi:g} deg: check the calibration [adc.{side}] in haptic.toml",
                    )
                )
            else:
                out.append(CheckResult("adc", f"{joint} ({pin})", PASS, value))
    return out


# -- Tekscan ---------------------------------------------------------------------------------


def check_tekscan(cfg: RigConfig, *, stream_s: float = 1.0) -> list[CheckResult]:
    tc = cfg.tekscan
    if not tc.enabled:
        return [
            CheckResult(
                "tekscan", "enabled", PASS, "disabled in haptic.toml (kinesthetic-only rig)"
            )
        ]
    if tc.host is None:
        return [
            CheckResult(
                "tekscan",
                "configured",
                FAIL,
                "tekscan.host is not set",
                'set host = "192.168.1.20" under [tekscan] in haptic.toml, '
                "or enabled = false for a kinesthetic-only rig",
            )
        ]
    from ..drivers.tekscan import RAW_SATURATED, stuck_sensels

    try:
        client = devices.make("tekscan", cfg)
        hello = client.open()
    except HapticError as exc:
        return [
            _error_result("tekscan", "connect", exc, "is the bridge running on the Tekscan PC?")
        ]
    out = [
        CheckResult(
            "tekscan",
            "connect",
            PASS,
            f"{hello.sensor_type}, {hello.rows}x{hello.cols}, {hello.frame_rate_hz:g} Hz, "
            f"bridge {hello.bridge_version}",
        )
    ]
    if (hello.rows, hello.cols) != (tc.rows, tc.cols):
        out.append(
            CheckResult(
                "tekscan",
                "sensor size",
                FAIL,
                f"{hello.rows}x{hello.cols}, config says {tc.rows}x{tc.cols}",
                "another sensor is plugged in, or fix tekscan.rows / tekscan.cols",
            )
        )
    stream = StreamAdapter(TEKSCAN, client, timeout_s=tc.timeout_s)
    try:
        frames, stream_error = stream.watch(stream_s)
    finally:
        client.close()
    if stream_error is not None:
        out.append(
            _error_result(
                "tekscan",
                "frames",
                stream_error,
                "is the sensor handle plugged in and the bridge streaming?",
            )
        )
    n = len(frames)
    achieved = stream.achieved_hz(frames)  # the bridge's clock, as for the ADC
    if achieved is not None:
        status = _rate_status(achieved, hello.frame_rate_hz) if hello.frame_rate_hz > 0 else PASS
        out.append(
            CheckResult(
                "tekscan",
                "rate",
                status,
                f"{achieved:.0f} Hz of {hello.frame_rate_hz:g} Hz announced ({n} frames)",
                ""
                if status == PASS
                else "frames are late or lost: check the network to the Tekscan PC and its load",
            )
        )
        s = client.stats
        total = n + s.dropped
        status = _lost_status(s.dropped, total)
        if status == PASS and (s.corrupt or s.reconnects):
            status = WARN
        out.append(
            CheckResult(
                "tekscan",
                "link",
                status,
                f"{s.dropped} of {total} frames lost, {s.corrupt} corrupt, {s.reconnects} reconnects",
                "" if status == PASS else "check the network cable to the Tekscan PC",
            )
        )
    elif stream_error is None:
        out.append(
            CheckResult(
                "tekscan",
                "frames",
                FAIL,
                f"{n} frames in {stream_s:g} s",
                "the bridge connects but sends no frames: check the sensor handle",
            )
        )
    if frames:
        plain = [f.frame for f in frames]
        sat = int(stuck_sensels(plain, RAW_SATURATED).sum())
        if sat >= LIMITS["saturated_fail"]:
            status = FAIL
        elif sat >= LIMITS["saturated_warn"]:
            status = WARN
        else:
            status = PASS
        out.append(
            CheckResult(
                "tekscan",
                "saturated sensels",
                status,
                f"{sat} at {RAW_SATURATED} in every frame",
                ""
                if status == PASS
                else "nothing should press the sensor during the check; if nothing does, the sensor "
                "or its handle is damaged (a short)",
            )
        )
        dead, judged = _dead_in_contact(plain)
        if judged == 0:
            out.append(
                CheckResult(
                    "tekscan",
                    "dead sensels",
                    PASS,
                    "not judged: nothing presses the sensor (press it during the check to test)",
                )
            )
        else:
            out.append(
                CheckResult(
                    "tekscan",
                    "dead sensels",
                    PASS if dead == 0 else WARN,
                    f"{dead} at 0 inside a contact ({judged} sensels judged)",
                    ""
                    if dead == 0
                    else "broken traces in the sensor: replace it if they cover the contact area",
                )
            )
    return out


def _dead_in_contact(frames) -> tuple[int, int]:
    """Dead sensels that can be told from unloaded ones: (dead, sensels judged).

    A sensel that reads 0 is only suspicious where something presses: outside a contact a
    healthy sensel reads 0 too (and sensor noise is no contact). So a sensel is judged only
    when both its neighbours along its row, or both along its column, average at least
    ``dead_neighbour_mean_raw`` over the check (it lies inside a contact, not on its rim)
    and at least ``dead_patch_neighbours`` of its 8 neighbours do (the contact is a patch),
    and it is dead when it then reads 0 in every frame: the hole, row or column that a
    broken trace leaves in a contact patch.
    """
    cells = np.stack([f.cells for f in frames])
    mask = frames[0].mask
    pressed = np.pad(
        np.where(mask, cells.mean(axis=0), 0.0) >= LIMITS["dead_neighbour_mean_raw"], 1
    )
    between_row = pressed[1:-1, :-2] & pressed[1:-1, 2:]
    between_col = pressed[:-2, 1:-1] & pressed[2:, 1:-1]
    # ... and the contact is a patch around it, not two hot sensels of an unloaded sensor's
    # fixed pattern that happen to flank a quiet one
    around = sum(
        pressed[1 + dr : pressed.shape[0] - 1 + dr, 1 + dc : pressed.shape[1] - 1 + dc].astype(int)
        for dr in (-1, 0, 1)
        for dc in (-1, 0, 1)
        if (dr, dc) != (0, 0)
    )
    judged = (between_row | between_col) & (around >= LIMITS["dead_patch_neighbours"]) & mask
    dead = judged & np.all(cells == 0, axis=0)
    return int(dead.sum()), int(judged.sum())
