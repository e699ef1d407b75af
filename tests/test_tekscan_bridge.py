"""The Tekscan bridge: codec, and the Linux client against the virtual bridge over TCP."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic.drivers.tekscan import RAW_SATURATED, dead_sensels, stuck_sensels
from haptic.drivers.tekscan_bridge import (
    HEADER_SIZE,
    MAGIC,
    MSG_FRAME,
    MSG_HELLO,
    BridgeDecoder,
    BridgeHello,
    TekscanBridgeClient,
    encode_frame,
    encode_hello,
    encode_message,
    parse_frame,
    parse_hello,
)
from haptic.errors import TekscanError, UsageError
from haptic.virtual.faults import parse_fault
from haptic.virtual.tekscan_bridge import VirtualTekscanBridge

ROWS, COLS = 28, 50


class PressPlant:
    """Just enough plant for the bridge: a fixed, loaded tactile image."""

    def __init__(self, value: int = 40) -> None:
        rng = np.random.default_rng(3)
        self.image = rng.integers(value, value + 60, size=(ROWS, COLS)).astype(np.uint8)
        self.calls = 0

    def tactile(self) -> np.ndarray:
        self.calls += 1
        return self.image


@pytest.fixture
def bridge_factory():
    made: list[VirtualTekscanBridge] = []

    def make(*faults: str, rate: float = 200.0, plant=None) -> VirtualTekscanBridge:
        b = VirtualTekscanBridge(
            plant or PressPlant(), [parse_fault(f) for f in faults], frame_rate_hz=rate, seed=7
        )
        b.start()
        made.append(b)
        return b

    yield make
    for b in made:
        b.stop()


def client_for(b: VirtualTekscanBridge, **kw) -> TekscanBridgeClient:
    # long: a bridge thread descheduled on a busy machine is not a stall (stall tests set theirs)
    kw.setdefault("timeout_s", 10.0)
    return TekscanBridgeClient("127.0.0.1", b.port, **kw)


# -- codec ----------------------------------------------------------------------------------


def test_frame_and_hello_round_trip():
    cells = np.arange(ROWS * COLS, dtype=np.uint32).reshape(ROWS, COLS) % 256
    hello = BridgeHello(ROWS, COLS, 100.0, "6077", "bridge 1.0")
    data = encode_hello(hello) + encode_frame(41, 123_456_789, cells.astype(np.uint8))
    msgs = BridgeDecoder().feed(data)
    assert [m.type for m in msgs] == [MSG_HELLO, MSG_FRAME]
    assert parse_hello(msgs[0].payload) == hello
    assert msgs[1].seq == 41 and msgs[1].t_us == 123_456_789
    np.testing.assert_array_equal(parse_frame(msgs[1].payload), cells)
    assert len(data) == 2 * (HEADER_SIZE + 4) + (8 + 1 + 4 + 1 + 10) + (4 + ROWS * COLS)


def test_decoder_byte_by_byte_and_resync_after_garbage():
    frames = [encode_frame(i, i * 10_000, np.full((3, 4), i, np.uint8)) for i in range(1, 6)]
    bad = bytearray(frames[2])
    bad[HEADER_SIZE + 6] ^= 0x55  # a cell byte: the CRC fails
    stream = (
        b"\x00junkTK\x01" + frames[0] + frames[1] + bytes(bad) + b"TTKK" + frames[3] + frames[4]
    )
    d = BridgeDecoder()
    got = []
    for b in stream:
        got += d.feed(bytes([b]))
    assert [m.seq for m in got] == [1, 2, 4, 5]
    assert d.corrupt >= 1 and d.garbage_bytes >= len(bad)


def test_corrupted_length_is_caught_without_waiting():
    d = BridgeDecoder()
    d.frame_payload = 4 + 12
    good = encode_frame(2, 0, np.zeros((3, 4), np.uint8))
    bad = bytearray(encode_frame(1, 0, np.zeros((3, 4), np.uint8)))
    bad[5] = 0x40  # length field now ~16 KiB
    assert [m.seq for m in d.feed(bytes(bad) + good)] == [2]


def test_other_protocol_version_is_flagged():
    msg = bytearray(encode_message(MSG_HELLO, b""))
    msg[2] = 9
    import zlib

    msg[-4:] = zlib.crc32(bytes(msg[:-4])).to_bytes(4, "little")
    d = BridgeDecoder()
    assert d.feed(bytes(msg)) == [] and d.wrong_version == 9


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.binary(max_size=40),
            st.sampled_from([MAGIC, b"T", b"K"]),
            st.integers(0, 255).map(lambda v: encode_frame(v, v, np.full((2, 2), v, np.uint8))),
        ),
        max_size=20,
    )
)
def test_fuzz_decoder_never_raises_and_keeps_good_frames(chunks):
    d = BridgeDecoder()
    out = []
    for c in chunks:
        out += d.feed(c)
    for m in out:
        if m.type == MSG_FRAME:
            parse_frame(m.payload)  # everything that passed the CRC is a well-formed frame


# -- client against the virtual bridge --------------------------------------------------------


def test_hello_and_frames(bridge_factory):
    plant = PressPlant()
    b = bridge_factory(plant=plant, rate=150.0)
    with client_for(b) as c:
        assert c.hello == BridgeHello(ROWS, COLS, 150.0, "6077", "virtual-bridge 1.0")
        # at least 20; a busy machine reads late, in bigger batches: take what is buffered too
        frames = c.read(20)
        frames += c.read_available()
        assert c.stats.frames == len(frames) >= 20 and c.stats.dropped == 0
    idx = [f.index for f in frames]
    assert idx == list(range(idx[0], idx[0] + len(frames)))
    assert all(b.t_s > a.t_s for a, b in zip(frames, frames[1:], strict=False))
    assert all(b.t_host_s >= a.t_host_s for a, b in zip(frames, frames[1:], strict=False))
    f = frames[-1]
    assert f.frame.cells.dtype == np.float64 and f.frame.mask.all()
    np.testing.assert_array_equal(f.frame.cells, plant.image)
    np.testing.assert_array_equal(f.raw, plant.image)


def test_read_available_does_not_block(bridge_factory):
    # a bridge that never sends a frame: read_available answers [] instead of waiting
    with client_for(bridge_factory("tekscan.stall@0")) as c:
        assert c.read_available() == []
    with client_for(bridge_factory(rate=100.0)) as c:
        c.read(1)
        got = []
        deadline = time.monotonic() + 2.0
        while len(got) < 3 and time.monotonic() < deadline:
            got += c.read_available()
            time.sleep(0.01)
        assert len(got) >= 3


def test_gap_fault_counts_dropped_frames(bridge_factory):
    b = bridge_factory("tekscan.gap=0.3")
    with client_for(b) as c:
        frames = c.read(60)
        frames += c.read_available()  # what read() took in beyond the 60 is counted too
        span = frames[-1].index - frames[0].index + 1
        assert c.stats.dropped > 0
        assert c.stats.frames + c.stats.dropped == span
    # every sequence gap the client saw is a frame the bridge skipped: by the gap fault, or, when
    # a busy machine slowed this client, by the bridge's bounded send backlog
    assert b.skipped["gap"] > 0
    assert b.skipped["gap"] + b.skipped["backlog"] >= c.stats.dropped


def test_stall_times_out_naming_host_port(bridge_factory):
    b = bridge_factory("tekscan.stall@0.2")
    with client_for(b, timeout_s=0.4) as c:
        with pytest.raises(TekscanError) as e:
            c.read(1000)
    assert f"127.0.0.1:{b.port}" in str(e.value) and "no frame" in str(e.value)


def test_stall_with_duration_resumes_after_a_gap(bridge_factory):
    b = bridge_factory("tekscan.stall=0.3@0.1")
    with client_for(b, timeout_s=1.5) as c:
        c.read(100)
        assert c.stats.dropped >= 20  # about 0.3 s at 200 Hz skipped, seen as a sequence gap


def test_disconnect_is_survived_by_reconnecting(bridge_factory):
    b = bridge_factory("tekscan.disconnect@0.2")
    with client_for(b) as c:
        c.read(100)
        assert c.stats.reconnects == 1 and c.connected


def test_disconnect_while_polling_read_available(bridge_factory):
    b = bridge_factory("tekscan.disconnect@0.2")
    with client_for(b) as c:
        got = []
        deadline = time.monotonic() + 5.0
        while (c.stats.reconnects == 0 or len(got) < 80) and time.monotonic() < deadline:
            got += c.read_available()
            time.sleep(0.005)
        assert c.stats.reconnects == 1 and len(got) >= 80
        idx = [f.index for f in got]
        assert idx == sorted(idx) and c.stats.frames == len(got)


def test_disconnect_without_reconnect_is_an_error(bridge_factory):
    b = bridge_factory("tekscan.disconnect@0.1")
    with client_for(b, reconnect=False) as c:
        with pytest.raises(TekscanError, match="closed the connection"):
            c.read(200)


def test_garbage_is_rejected_and_frames_keep_coming(bridge_factory):
    plant = PressPlant()
    b = bridge_factory("tekscan.garbage=0.2", plant=plant)
    with client_for(b) as c:
        frames = c.read(80)
        assert c.stats.corrupt > 0
    for f in frames:
        np.testing.assert_array_equal(f.raw, plant.image)  # no corrupted frame got through


def test_saturated_and_dead_sensels(bridge_factory):
    b = bridge_factory("tekscan.saturate=3", "tekscan.dead=2")
    with client_for(b) as c:
        frames = [lf.frame for lf in c.read(10)]
    assert int(stuck_sensels(frames, RAW_SATURATED).sum()) == 3
    assert int(dead_sensels(frames).sum()) == 2


def test_bridge_error_message_is_raised(bridge_factory):
    b = bridge_factory("tekscan.error@0.1")
    with client_for(b, reconnect=False) as c:
        with pytest.raises(TekscanError, match="reports: TekCaptureDataFrame failed"):
            c.read(500)


def test_unknown_fault_and_bad_values_are_usage_errors():
    with pytest.raises(UsageError, match="unknown fault"):
        VirtualTekscanBridge(PressPlant(), [parse_fault("tekscan.explode")])
    with pytest.raises(UsageError, match="probability"):
        VirtualTekscanBridge(PressPlant(), [parse_fault("tekscan.gap=3")])


def test_connection_refused_names_host_port_and_hint():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(TekscanError) as e:
        TekscanBridgeClient("127.0.0.1", port, timeout_s=0.5).open()
    assert f"127.0.0.1:{port}" in str(e.value)
    assert "is the bridge running on the Tekscan PC? see firmware_notes/tekscan_bridge.md" in str(
        e.value
    )


def test_a_silent_server_is_not_taken_for_a_bridge():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    accepted = []
    t = threading.Thread(target=lambda: accepted.append(srv.accept()), daemon=True)
    t.start()
    try:
        with pytest.raises(TekscanError, match="no HELLO"):
            TekscanBridgeClient("127.0.0.1", port, timeout_s=0.3).open()
    finally:
        t.join(1.0)
        for conn, _ in accepted:
            conn.close()
        srv.close()


def test_read_before_open_is_an_error():
    with pytest.raises(TekscanError, match="not open"):
        TekscanBridgeClient("127.0.0.1", 1).read()


def test_registered_in_the_virtual_rig():
    from haptic.virtual.rig import DEVICE_FACTORIES

    dev = DEVICE_FACTORIES["tekscan"](PressPlant(), [], None)
    try:
        ep = dev.start()
        assert (
            dev.name == "tekscan"
            and ep == {"host": "127.0.0.1", "port": ep["port"]}
            and ep["port"] > 0
        )
    finally:
        dev.stop()


def test_reference_windows_bridge_network_half_in_fake_mode():
    # Only the --fake sensor can run here; the TekAPI half is untested (no Windows, no handle).
    import importlib.util
    from pathlib import Path

    path = (
        Path(__file__).resolve().parents[1]
        / "firmware_notes"
        / "tekscan_bridge"
        / "bridge_windows.py"
    )
    spec = importlib.util.spec_from_file_location("bridge_windows", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    bridge = mod.Bridge(mod.FakeSensor(ROWS, COLS), "6077", 200.0, "127.0.0.1", 0)
    t = threading.Thread(target=bridge.serve_forever, daemon=True)
    t.start()
    try:
        with TekscanBridgeClient("127.0.0.1", bridge.port, timeout_s=10.0) as c:
            assert c.hello == BridgeHello(ROWS, COLS, 200.0, "6077", mod.BRIDGE_VERSION)
            frames = c.read(10)
        assert frames[-1].raw.shape == (ROWS, COLS)
        assert [f.index for f in frames] == list(range(frames[0].index, frames[0].index + 10))
    finally:
        bridge.stop.set()
        t.join(2.0)
