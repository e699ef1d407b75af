import numpy as np

from haptic.acquisition.recorder import _spread


def test_batch_is_spread_back_along_the_device_clock():
    out = _spread(10.0, np.array([1.000, 1.005, 1.010]), [])
    assert np.allclose(out, [9.990, 9.995, 10.0])


def test_host_times_stay_strictly_increasing_across_batches():
    first = _spread(10.0, np.array([1.0, 1.005]), [])
    # a late batch whose spread would reach back before the previous batch's stamps
    second = _spread(10.001, np.array([1.010, 1.015, 1.015]), first)
    times = first + second
    assert np.all(np.diff(times) > 0)
    assert second[0] > first[-1]  # pushed just past the previous batch, not before it
    assert second[1] == 10.001  # untouched where the spread was already increasing
