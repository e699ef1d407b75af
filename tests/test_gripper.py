"""The virtual gripper's physics and its object catalog (fake clock: no waiting)."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from haptic.acquisition.profile import EpProfile
from haptic.config import EpConfig
from haptic.errors import UsageError
from haptic.virtual.catalog import get_object
from haptic.virtual.gripper import VirtualGripper
from haptic.virtual.objects import CATALOG, PUBLISHED_NAMES
from haptic.virtual.plant import Plant


class FakeClock:
    def __init__(self) -> None:
        self.t = 500.0

    def __call__(self) -> float:
        return self.t


def run_ep(obj, seed=0, *, hz=50.0):
    """A full default EP on the plant; per control step: theta_a (2), theta_2 (2), force (2)."""
    clock = FakeClock()
    g = VirtualGripper(obj, seed, clock=clock)
    prof = dataclasses.replace(EpProfile.from_config(EpConfig()), control_hz=hz)
    t, pwm = prof.schedule()
    t0 = clock.t
    rows, frames = [], {}
    ws, we = prof.squeeze_window_s
    at = {int(np.searchsorted(t, ws)): "contact", int(np.searchsorted(t, we)): "peak"}
    for i, (ti, p) in enumerate(zip(t, pwm, strict=True)):
        clock.t = t0 + ti
        for f in (0, 1):
            g.command(f, p, True)
        s0, s1 = g.servo_state(0), g.servo_state(1)
        d = g.distal_deg()
        snap = g.snapshot()
        rows.append([s0.position_deg, s1.position_deg, *d, *snap["force_n"]])
        if i in at:
            frames[at[i]] = g.tactile()
    return g, clock, t, pwm, np.array(rows), prof, frames


def test_is_a_plant():
    assert isinstance(VirtualGripper("sponge", 0), Plant)


def test_catalog_has_the_published_objects(lhf_dir):
    folders = sorted(
        p.name.rstrip("_")
        for p in (lhf_dir / "Kinesthetic-Data").iterdir()
        if p.is_dir() and any(p.glob("*.mat"))
    )
    assert len(folders) == 36
    assert sorted(PUBLISHED_NAMES) == folders
    assert "sponge" in CATALOG


def test_unknown_object_lists_the_catalog():
    with pytest.raises(UsageError) as e:
        get_object("spnge")
    assert "sponge_tube" in str(e.value) and "nut_m6" in str(e.value)


def test_stiff_can_stops_earlier_than_soft_sponge():
    *_, can, prof_c, _ = run_ep("soda_can")
    *_, sponge, prof_s, _ = run_ep("sponge_rough")

    # travel of the actuated joints during the squeeze, from contact to the peak PWM
    def travel(rows, t, prof):
        ws, we = prof.squeeze_window_s
        i0, i1 = np.searchsorted(t, ws), np.searchsorted(t, we)
        return rows[i1, :2].mean() - rows[i0, :2].mean()

    _, _, t, *_ = run_ep("soda_can")
    assert travel(can, t, prof_c) < 0.5 * travel(sponge, t, prof_s)
    assert can[:, :2].max() < sponge[:, :2].max()


def test_bigger_object_stops_earlier():
    small = dataclasses.replace(get_object("tennis_ball"), size_mm=40.0, name="small")
    big = dataclasses.replace(get_object("tennis_ball"), size_mm=65.0, name="big")
    *_, r_small, _, _ = run_ep(small)
    *_, r_big, _, _ = run_ep(big)
    assert r_big[:, :2].max() < r_small[:, :2].max() - 10.0


def test_published_ranges_roughly_hold():
    _, _, t, _, rows, prof, _ = run_ep("sponge_tube", seed=3)
    i1 = np.searchsorted(t, prof.squeeze_window_s[1])
    theta_a, theta_2 = rows[i1, :2].mean(), rows[i1, 2:4].mean()
    assert 60 < theta_a < 85  # published: ends near 73 deg
    assert 40 < theta_2 < 65  # published: ends near 50-60 deg


def test_soft_patch_grows_with_squeeze_and_tactile_is_quantised():
    *_, frames = run_ep("sponge_smooth")
    contact, peak = frames["contact"], frames["peak"]
    assert contact.shape == (28, 50) and contact.dtype == np.uint8
    assert (peak > 12).sum() > 2 * max(1, (contact > 12).sum())
    assert not np.any((peak > 0) & (peak < 4))  # the noise threshold
    *_, can_frames = run_ep("soda_can")
    assert can_frames["peak"].max() == 255  # a can saturates the sensor


def test_release_has_hysteresis_and_torque_off_opens():
    g, clock, t, pwm, rows, prof, _ = run_ep("sponge_rough")
    ws, we = prof.squeeze_window_s
    # the same PWM on the way up and on the way down: the gearbox and the foam hold the fingers closed
    up = np.searchsorted(t, ws + 0.5 * prof.ramp_s)
    down = np.searchsorted(t, we + 0.5 * prof.ramp_s)
    assert pwm[up] == pytest.approx(pwm[down], abs=0.01)
    assert rows[down, 0] > rows[up, 0] + 3.0
    for f in (0, 1):
        g.command(f, 0.0, False)
    clock.t += 3.0
    assert g.servo_state(0).position_deg == pytest.approx(0.0, abs=1e-6)
    assert g.snapshot()["force_n"] == [0.0, 0.0]


def test_new_pose_each_time_torque_goes_on():
    clock = FakeClock()
    g = VirtualGripper("nut_m6", 1, clock=clock)
    seen = []
    for _ in range(4):
        g.command(0, 0.3, True)
        g.command(1, 0.3, True)  # still on: no new pose
        seen.append(tuple(g.snapshot()["contact_deg"]))
        clock.t += 0.5
        g.command(0, 0.0, False)
        g.command(1, 0.0, False)
        clock.t += 2.0
    assert g.snapshot()["poses_drawn"] == 5  # the first at construction
    assert len(set(seen)) == 4


def _trajectory(name, seed):
    """The 41-sample kinesthetic trajectory over the squeeze window."""
    _, _, t, _, rows, prof, _ = run_ep(name, seed=seed)
    grid = np.linspace(*prof.squeeze_window_s, 41)
    return np.stack([np.interp(grid, t, rows[:, k]) for k in range(4)], axis=1)


def test_brick_bags_confuse_each_other():
    bags = [
        "constructable_green_brick",
        "constructable_red_brick",
        "constructable_yellow_brick",
        "constructable_mixed_brick",
    ]
    # the same pose (seed) for every object: what remains is what the objects themselves differ by
    traj = {name: _trajectory(name, 7) for name in bags + ["soda_can", "nut_m6", "sponge_tube"]}
    dist = lambda a, b: float(np.abs(traj[a] - traj[b]).mean())  # noqa: E731
    within = max(dist(a, b) for a in bags for b in bags)
    between = min(dist(bags[0], o) for o in ("soda_can", "nut_m6", "sponge_tube"))
    print(f"within {within:.2f} deg, between {between:.2f} deg")
    assert within < 5.0
    assert between > 1.5 * within


def test_thread_safe_under_concurrent_calls():
    g = VirtualGripper("sponge", 0)
    errors = []

    def hammer(fn):
        try:
            for _ in range(300):
                fn()
        except Exception as exc:  # noqa: BLE001 - the test reports any failure
            errors.append(exc)

    threads = [
        threading.Thread(target=hammer, args=(fn,))
        for fn in (
            lambda: g.command(0, 0.4, True),
            lambda: g.servo_state(1),
            g.distal_deg,
            g.tactile,
        )
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors


def test_full_pwm_against_a_blocked_finger_trips_overload():
    clock = FakeClock()
    g = VirtualGripper("soda_can", 0, clock=clock)
    for f in (0, 1):
        g.command(f, 1.0, True)
    clock.t += 1.0
    assert not g.servo_state(0).overload  # still closing, then blocked for less than 3 s
    clock.t += 4.0
    assert g.servo_state(0).overload and g.servo_state(1).overload
    g.command(0, 0.9, True)
    clock.t += 0.1
    assert not g.servo_state(0).overload


def test_a_rested_open_finger_still_closes_at_pwm_min():
    # the fingers rest open for a while (torque off) before the EP: the approach must still close them
    clock = FakeClock()
    g = VirtualGripper("sponge_tube", 0, clock=clock)
    clock.t += 5.0
    g.servo_state(0)
    for f in (0, 1):
        g.command(f, 0.05, True)
    clock.t += 6.0
    g.servo_state(0)  # advance to now
    snap = g.snapshot()
    assert snap["force_n"][0] > 0 and snap["force_n"][1] > 0  # reached the object
