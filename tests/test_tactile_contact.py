"""The contact-patch descriptors (``tactile_contact``) and the floored nearest-neighbour
network of the ``default`` preset (issue 11: tactile recognition across placements)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from haptic.classify.inputs import CONTACT_FEATURES, InputTransform, _tactile_contact_raw
from haptic.classify.models import TactileNearest
from haptic.grasp import TACTILE_SHAPE


def _patch(rows: int, cols: int, at: tuple[int, int], value: float = 127.5) -> np.ndarray:
    x = np.zeros((1, *TACTILE_SHAPE), np.float32)
    r, c = at
    x[0, 10, r : r + rows, c : c + cols] = value  # one frame: the peak image is that frame
    x[0, 11, r : r + rows, c : c + cols] = value / 2
    return x


def test_a_uniform_patch_has_the_descriptors_worked_out_by_hand():
    f = _tactile_contact_raw(torch.as_tensor(_patch(3, 5, (4, 7)))).numpy()[0]
    assert f.shape == (CONTACT_FEATURES,)
    # discrete uniform spreads: var over 3 rows = 2/3, over 5 columns = 2
    np.testing.assert_allclose(f[:2], [np.sqrt(2 / 3), np.sqrt(2.0)], rtol=1e-5)
    np.testing.assert_allclose(f[2], np.sqrt(1 / 3), rtol=1e-5)
    np.testing.assert_allclose(f[3:], [15 * 0.5 / 100, 15 / 100, 0.5, 0.5, 0.5], rtol=1e-5)


@pytest.mark.parametrize("where", [(0, 0), (20, 40), (11, 3)])
def test_the_descriptors_do_not_move_with_the_patch_or_turn_with_it(where):
    rng = np.random.default_rng(3)
    shape = rng.uniform(20, 255, (6, 9)).astype(np.float32)
    x = np.zeros((3, *TACTILE_SHAPE), np.float32)
    x[0, 5, 2:8, 2:11] = shape
    r, c = where
    x[1, 5, r : r + 6, c : c + 9] = shape
    x[2, 5, r : r + 6, c : c + 9] = shape[::-1, ::-1]  # the object turned half round
    f = _tactile_contact_raw(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(f[1], f[0], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(f[2], f[0], rtol=1e-4, atol=1e-6)


def test_no_contact_gives_finite_descriptors():
    f = InputTransform("tactile_contact").fit(
        np.concatenate([np.zeros((1, *TACTILE_SHAPE), np.float32), _patch(3, 5, (1, 1))])
    )(np.zeros((2, *TACTILE_SHAPE), np.float32))
    assert torch.isfinite(f).all()


def test_the_floor_keeps_every_class_possible_and_ranks_as_before():
    torch.manual_seed(0)
    mem, y = torch.randn(12, 8), torch.arange(12) % 4
    plain, floored = TactileNearest(4, 8), TactileNearest(4, 8, floor=0.05)
    for net in (plain, floored):
        net.memorise(mem, y)
        net.log_tau.data.fill_(np.log(0.1))  # a sharp kernel: the plain network is sure
        net.eval()
    q = mem[:5] + 0.01
    p_plain, p_floor = plain(q).softmax(1), floored(q).exp()
    torch.testing.assert_close(p_floor.sum(1), torch.ones(5))
    assert (p_floor >= 0.05 / 4 - 1e-7).all() and (p_plain.min() < 1e-6)
    assert (p_floor.argmax(1) == p_plain.argmax(1)).all()
    with pytest.raises(TypeError, match="floor"):
        TactileNearest(4, 8, floor=1.0)


def test_the_default_tactile_network_recognises_a_patch_it_saw_elsewhere_on_the_sensor():
    """Three objects told apart by the size and firmness of their patch, every grasp placed
    anywhere on the sensor: trained on some placements, tested on others."""
    from haptic.classify.presets import get_preset
    from haptic.classify.train import ModalityClassifier

    rng = np.random.default_rng(11)
    kinds = {"small_soft": (3, 4, 60.0), "wide_firm": (5, 12, 200.0), "long": (12, 3, 120.0)}
    x, labels = [], []
    for name, (h, w, v) in kinds.items():
        for _ in range(8):
            r, c = rng.integers(0, 28 - h), rng.integers(0, 50 - w)
            g = np.zeros(TACTILE_SHAPE, np.float32)
            for t in range(TACTILE_SHAPE[0]):
                g[t, r : r + h, c : c + w] = v * min(t, 10) / 10 * rng.uniform(0.9, 1.1)
            x.append(g)
            labels.append(name)
    x, labels = np.stack(x), np.array(labels)
    spec = get_preset("default").tactile
    clf = ModalityClassifier("tactile", spec.arch, spec.hparams, spec.transform, spec.config)
    train = np.arange(len(x)) % 8 < 5
    clf.fit(x[train], labels[train], seed=0)
    p = clf.predict_proba(x[~train])
    assert (np.array(clf.classes)[p.argmax(1)] == labels[~train]).mean() == 1.0
    assert p.min() >= 0.05 / 3 - 1e-6
    again = ModalityClassifier.from_state(clf.state())
    np.testing.assert_allclose(again.predict_proba(x[~train]), p, rtol=1e-5)


def test_the_cli_offers_every_preset():
    from haptic.classify.presets import PRESETS
    from haptic.commands.classify import PRESET_NAMES

    assert set(PRESET_NAMES) == set(PRESETS)


def test_max_pooling_lets_the_nearest_placement_decide():
    # class 0 was seen in four placements far apart, class 1 in one near the query: the mean
    # over class 0's grasps is dragged down by the far placements, its nearest grasp is not
    mem = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0], [0.0, 1.2]])
    y = torch.tensor([0, 0, 0, 0, 1])
    q = torch.tensor([[0.0, 0.1]])
    got = {}
    for pool in ("mean", "max"):
        net = TactileNearest(2, 2, pool=pool)
        net.memorise(mem, y)
        net.log_tau.data.fill_(0.0)
        net.eval()
        got[pool] = int(net(q).argmax(1))
    assert got == {"mean": 1, "max": 0}
    with pytest.raises(TypeError, match="pool"):
        TactileNearest(2, 2, pool="median")


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda sd: sd.update(memory=sd["memory"][:, :3]), "memory has shape"),
        (lambda sd: sd.update(memory_y=sd["memory_y"][:2]), "memory_y has shape"),
        (lambda sd: sd.update(memory_y=sd["memory_y"] + 7), "labels outside"),
    ],
)
def test_a_damaged_memory_is_refused_on_load(damage, match):
    net = TactileNearest(4, 8)
    net.memorise(torch.randn(12, 8), torch.arange(12) % 4)
    sd = {k: v.clone() for k, v in net.state_dict().items()}
    damage(sd)
    with pytest.raises(RuntimeError, match=match):
        TactileNearest(4, 8).load_state_dict(sd)
