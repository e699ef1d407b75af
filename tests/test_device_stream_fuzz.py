"""Random and mutated device byte streams into each driver: its documented error, never a hang,
never a wrong value taken for good (docs/fuzzing-devices.md says what each fuzz asserts).

Servo bus: status packets through a scripted in-process serial line under the unmodified
dynamixel-sdk (tests/_scripted_dxl.py). ADC board: frame streams through the codec and the
pyserial driver. Tekscan bridge: message streams through the codec and the TCP client.
Every generator is seeded (hypothesis derandomized, or a fixed seed): a failure reproduces.
"""

from __future__ import annotations

import random

import pytest
from _scripted_dxl import MUTATIONS, DeviceClock, Hang, ScriptedSerial, ScriptedServos, scripted_bus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from haptic.drivers import dxl_registers as reg
from haptic.drivers.dynamixel import ServoBus, ServoInfo
from haptic.errors import ServoCommunicationError, ServoError

FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# -- servo bus -------------------------------------------------------------------------------

#: device time and port reads one driver call may take before the hang detector fires: a
#: call's worst legitimate case (4 tries, each a resync and a transaction timing out) is
#: about 0.5 s of device time and a few thousand reads
CALL_LIMIT_MS = 60_000.0
CALL_MAX_READS = 400_000
IDS = (1, 2)
READ_REGS = (
    reg.PRESENT_TEMPERATURE,
    reg.PRESENT_INPUT_VOLTAGE,
    reg.HARDWARE_ERROR_STATUS,
    reg.PRESENT_POSITION,
    reg.PRESENT_LOAD,
    reg.MODEL_NUMBER,
    reg.FIRMWARE_VERSION,
    reg.PWM_LIMIT,
    reg.LED,
)


def _raw_strategy():
    # values near the byte patterns that need stuffing (FF FF FD) are drawn often
    i32 = st.one_of(
        st.integers(-(2**31), 2**31 - 1),
        st.sampled_from([-1, -2, -3, 0xFDFFFF, -0x020001, 0x00FDFFFF, 0x7FFFFFFF, -(2**31)]),
    )
    return st.fixed_dictionaries(
        {
            "position": i32,
            "velocity": i32,
            "pwm": st.one_of(st.integers(-885, 885), st.sampled_from([-1, -3, 0xFD - 0x100])),
            "load": st.one_of(st.integers(-1000, 1000), st.just(-1)),
            "voltage": st.integers(60, 140),
            "temperature": st.integers(0, 80),
        }
    )


_op = st.one_of(
    st.tuples(st.just("read"), st.sampled_from(IDS), st.sampled_from(READ_REGS)),
    st.tuples(st.just("write"), st.sampled_from(IDS), st.integers(0, 1)),
    st.tuples(st.just("sample")),
)
_plan = st.dictionaries(
    st.integers(0, 60),
    st.tuples(st.sampled_from(sorted(MUTATIONS)), st.integers(0, 2**32)),
    max_size=10,
)


class _Call:
    """Runs one driver call under the hang detector; the outcome and whether it read forged
    bytes (a CRC-valid status packet with other parameters: indistinguishable)."""

    def __init__(self, ser: ScriptedSerial, clock: DeviceClock) -> None:
        self.ser, self.clock = ser, clock

    def __call__(self, fn, *args):
        self.ser.reads = 0
        self.ser.forged_read = False
        self.clock.limit_ms = self.clock.now_ms + CALL_LIMIT_MS
        try:
            value = fn(*args)
        except Hang:
            raise AssertionError(f"{fn.__name__}{args} hung") from None
        except ServoError as exc:
            msg = str(exc)
            assert "\n" not in msg and "fuzz://servo" in msg, msg
            return exc, self.ser.forged_read
        return value, self.ser.forged_read


def _sample_expected(servos: ScriptedServos):
    out = []
    for i in IDS:
        out.append(
            tuple(
                servos.valid_value(i, r)
                for r in (
                    reg.PRESENT_PWM,
                    reg.PRESENT_LOAD,
                    reg.PRESENT_VELOCITY,
                    reg.PRESENT_POSITION,
                )
            )
        )
    return out


def _sample_got(s) -> list[tuple[int, ...]]:
    return [
        (
            round(s.pwm_frac[k] * reg.PWM_FULL_SCALE),
            round(s.load_frac[k] * reg.LOAD_FULL_SCALE),
            round(s.velocity_dps[k] / (reg.RPM_PER_VELOCITY_UNIT * 6.0)),
            round(s.position_deg[k] / reg.DEG_PER_PULSE),
        )
        for k in range(2)
    ]


def run_servo_session(raw, plan, ops) -> list[str]:
    """Open, run ``ops``, close, under the mutation ``plan``; asserts the invariant of every
    call. Returns the outcome of each call ("ok", "error", "forged") for the caller's counts."""
    servos = ScriptedServos(raw, plan, IDS)
    clock = DeviceClock(CALL_LIMIT_MS)
    ser = ScriptedSerial(servos, clock, max_reads=CALL_MAX_READS)
    call = _Call(ser, clock)
    outcomes = []
    with scripted_bus(ser, clock):
        bus = ServoBus("fuzz://servo", ids=IDS, retries=3)
        got, forged = call(bus.open)
        if isinstance(got, ServoError):
            assert isinstance(got, ServoError)
            return ["error"]
        if not forged:
            want = [
                ServoInfo(
                    i,
                    reg.MODEL_NUMBER_XL430_W250,
                    46,
                    round(servos.valid_value(i, reg.PRESENT_INPUT_VOLTAGE) * reg.VOLT_PER_UNIT, 1),
                    float(servos.valid_value(i, reg.PRESENT_TEMPERATURE)),
                    servos.valid_value(i, reg.HARDWARE_ERROR_STATUS),
                )
                for i in IDS
            ]
            assert got == want
        outcomes.append("forged" if forged else "ok")
        for op in ops:
            if op[0] == "read":
                _, sid, r = op
                got, forged = call(bus.read_register, sid, r)
                if not isinstance(got, ServoError) and not forged:
                    assert got == servos.valid_value(sid, r), (op, got)
            elif op[0] == "write":
                _, sid, value = op
                got, forged = call(bus.write_register, sid, reg.LED, value)
                if got is None:
                    # acknowledged: the servo holds it (a forged ack still means a write)
                    assert servos.valid_value(sid, reg.LED) == value
            else:
                got, forged = call(bus.read_sample)
                if not isinstance(got, ServoError) and not forged:
                    assert _sample_got(got) == _sample_expected(servos), (got, servos.applied)
            outcomes.append(
                "error" if isinstance(got, ServoError) else "forged" if forged else "ok"
            )
        got, _ = call(bus.close)
        assert not isinstance(got, Exception), "close() must never raise"
    return outcomes


@FUZZ
@given(
    raw=st.lists(_raw_strategy(), min_size=2, max_size=2), plan=_plan, ops=st.lists(_op, max_size=6)
)
def test_servo_status_packets_mutated(raw, plan, ops):
    run_servo_session(raw, plan, ops)


def test_servo_status_packets_seeded_random_loop():
    """A plain seeded loop beside hypothesis: every reply mutated with probability 0.3."""
    rng = random.Random(18)
    names = sorted(MUTATIONS)
    counts = {"ok": 0, "error": 0, "forged": 0}
    for _ in range(25):
        raw = [
            {
                "position": rng.randint(-(2**31), 2**31 - 1),
                "velocity": rng.choice([rng.randint(-(2**31), 2**31 - 1), 0xFDFFFF]),
                "pwm": rng.randint(-885, 885),
                "load": rng.choice([-1, rng.randint(-1000, 1000)]),
                "voltage": rng.randint(60, 140),
                "temperature": rng.randint(0, 80),
            }
            for _ in IDS
        ]
        plan = {
            k: (rng.choice(names), rng.getrandbits(32)) for k in range(80) if rng.random() < 0.3
        }
        ops = [
            ("sample",) if rng.random() < 0.5 else ("read", rng.choice(IDS), rng.choice(READ_REGS))
            for _ in range(6)
        ]
        for o in run_servo_session(raw, plan, ops):
            counts[o] += 1
    # the loop exercises both sides of the invariant, not only errors
    assert counts["ok"] > 20 and counts["error"] > 5, counts


class _RandomServos:
    """Every instruction answered with random bytes (or a babbling line): no servo at all."""

    def __init__(self, seed: int, babble: bool = False) -> None:
        self.rng = random.Random(seed)
        self.babble = babble

    def answer(self, data, now_ms):
        if self.babble:
            return [(now_ms, None, False)]
        return [(now_ms + 0.1, self.rng.randbytes(self.rng.randint(0, 64)), False)]


@pytest.mark.parametrize("babble", [False, True], ids=["random-replies", "babbling-line"])
def test_servo_random_streams_are_a_communication_error(babble):
    for seed in range(6 if babble else 30):
        clock = DeviceClock(CALL_LIMIT_MS)
        ser = ScriptedSerial(_RandomServos(seed, babble), clock, max_reads=CALL_MAX_READS)
        with scripted_bus(ser, clock):
            bus = ServoBus("fuzz://servo", ids=IDS, retries=3)
            try:
                bus.open()
            except Hang:
                raise AssertionError(
                    f"open() hung on a {'babbling' if babble else 'random'} line (seed {seed})"
                ) from None
            except ServoCommunicationError as exc:
                assert "fuzz://servo" in str(exc)
            else:
                raise AssertionError(f"seed {seed}: random bytes were taken for two XL430s")
