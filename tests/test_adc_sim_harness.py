"""The simavr harness itself: scripted voltages over time, and clean stops.

Skips, naming the Debian packages, where the AVR toolchain or simavr is absent.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from haptic.drivers.potentiometer import PotentiometerBoard
from haptic.virtual import adc_firmware


@pytest.fixture(scope="module", autouse=True)
def firmware_built():
    missing = adc_firmware.missing_packages()
    if missing:
        pytest.skip("the simulated ADC firmware needs the Debian packages " + " ".join(missing))
    adc_firmware.build()


def _start(*args: str, **kw) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [str(adc_firmware.HARNESS), "--elf", str(adc_firmware.ELF), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )
    line = proc.stdout.readline()
    return proc, json.loads(line)["port"]


def _stats(proc: subprocess.Popen) -> dict:
    lines = [ln for ln in proc.stderr.read().splitlines() if ln.startswith("{")]
    return json.loads(lines[-1])


def test_a_script_drives_ramp_step_and_rail_on_simulated_time(tmp_path):
    script = tmp_path / "pots.txt"
    script.write_text(
        "# t_s  command\n"
        "0    set 0 1000\n"
        "0    set 1 4000\n"
        "0.5  ramp 0 1000 4000 1.0\n"
        "2.0  set 1 2000\n"
        "2.5  rail 1 high\n"
    )
    proc, port = _start("--script", str(script))
    try:
        with PotentiometerBoard(port, rate_hz=100.0, timeout_s=2.0) as adc:
            adc.start()
            samples = []
            while not samples or samples[-1].t_device_us - samples[0].t_device_us < 2_800_000:
                samples += adc.read(10)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    t = np.array([s.t_device_us for s in samples]) / 1e6  # the board's clock: simulated time
    c = np.stack([s.counts for s in samples]).astype(int)
    assert proc.returncode == 0
    # before the ramp A0 reads 1000 mV (204 counts), after it 4000 mV (818), rising between
    assert set(c[t < 0.45, 0]) == {204} and set(c[(t > 1.6) & (t < 2.8), 0]) == {818}
    ramp = c[(t > 0.55) & (t < 1.45), 0]
    assert len(ramp) > 50 and np.all(np.diff(ramp) >= 0) and ramp[0] < 300 and ramp[-1] > 700
    # the step on A1 at 2.0 s, and the rail at 2.5 s
    assert set(c[(t > 0.1) & (t < 1.95), 1]) == {818}
    assert set(c[(t > 2.05) & (t < 2.45), 1]) == {409}
    assert set(c[t > 2.55, 1]) == {1023}
    assert adc.stuck_channels([s for s, tt in zip(samples, t, strict=True) if tt > 2.55]) == [1]


def test_sigterm_stops_it_cleanly_with_statistics():
    proc, port = _start()
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    stats = _stats(proc)
    assert stats["sim_s"] > 0 and stats["cycles"] == pytest.approx(stats["sim_s"] * 16e6, rel=1e-3)
    assert not os.path.exists(port)  # the pty is gone with it


def test_it_stops_when_its_parent_dies():
    # a parent that starts the harness, says its pid, and is then killed with SIGKILL
    code = (
        "import subprocess, sys\n"
        f"p = subprocess.Popen([{str(adc_firmware.HARNESS)!r}, '--elf', {str(adc_firmware.ELF)!r}],"
        " stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
        "print(p.pid, flush=True)\n"
        "import time; time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    time.sleep(0.3)
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _alive(child):
        time.sleep(0.05)
    assert not _alive(child)


def test_a_malformed_script_names_the_line(tmp_path):
    script = tmp_path / "bad.txt"
    script.write_text("0 set 0 1000\n1 wobble 0\n")
    proc = subprocess.run(
        [str(adc_firmware.HARNESS), "--elf", str(adc_firmware.ELF), "--script", str(script)],
        capture_output=True,
        text=True,
        timeout=10,
    )
    assert proc.returncode == 2 and f"{script}:2: malformed line" in proc.stderr


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False
