"""From the dataset's arrays to network inputs, with statistics fitted on training grasps only.

Raw layouts (from :class:`haptic.dataset.arrays.GraspArrays`):
kinesthetic (n, 41, 4) degrees (theta_2l, theta_2r, theta_al, theta_ar); tactile (n, 21, 28, 50)
raw pressure units 0..255, time first.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from ..errors import ModelError
from ..grasp import KINESTHETIC_SHAPE, TACTILE_SHAPE  # noqa: F401 (part of this module's API)

TACTILE_FULL_SCALE = 255.0

#: channel permutation that mirrors the gripper left <-> right (theta_2l <-> theta_2r,
#: theta_al <-> theta_ar), for the angle channels followed by the velocity channels
MIRROR_CHANNELS = [1, 0, 3, 2, 5, 4, 7, 6]


class InputTransform:
    """A named, fitted preparation of one modality's raw array; its state is tensors only."""

    def __init__(self, name: str) -> None:
        if name not in TRANSFORMS:
            raise ModelError(
                f"unknown input transform {name!r}", hint=f"known: {', '.join(sorted(TRANSFORMS))}"
            )
        self.name = name
        self.stats: dict[str, torch.Tensor] = {}

    @property
    def raw_shape(self) -> tuple[int, ...]:
        return TACTILE_SHAPE if self.name.startswith("tactile") else KINESTHETIC_SHAPE

    def check(self, raw: np.ndarray) -> None:
        if raw.ndim != 1 + len(self.raw_shape) or tuple(raw.shape[1:]) != self.raw_shape:
            raise ModelError(
                f"{self.name}: grasps have shape {tuple(raw.shape[1:])}, "
                f"the model expects {self.raw_shape}",
                hint="the dataset was resampled differently from the training data",
            )

    def fit(self, raw: np.ndarray) -> InputTransform:
        self.check(raw)
        self.stats = TRANSFORMS[self.name][0](torch.as_tensor(raw, dtype=torch.float32))
        return self

    def __call__(self, raw: np.ndarray | torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(raw, dtype=torch.float32)
        self.check(x)
        return TRANSFORMS[self.name][1](x, self.stats)

    def state(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.stats.items()}

    def load_state(self, stats: dict[str, torch.Tensor]) -> InputTransform:
        self.stats = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in stats.items()}
        return self


# --- the transforms: (fit(raw) -> stats, apply(raw, stats) -> network input) ------------------


def _no_stats(raw: torch.Tensor) -> dict[str, torch.Tensor]:
    return {}


def _tactile_unit(x: torch.Tensor, stats: dict) -> torch.Tensor:
    # the published tactile files hold raw / 255, which is what the paper's network saw
    return x / TACTILE_FULL_SCALE


def _tactile_summary_raw(x: torch.Tensor) -> torch.Tensor:
    u = x / TACTILE_FULL_SCALE
    return F.avg_pool2d(torch.stack([u.amax(1), u.mean(1)], 1), 2)


def _tactile_summary_fit(raw: torch.Tensor) -> dict[str, torch.Tensor]:
    s = _tactile_summary_raw(raw)
    return {
        "mean": s.mean((0, 2, 3), keepdim=True)[0],
        "std": s.std((0, 2, 3), keepdim=True)[0].clamp_min(1e-6),
    }


def _tactile_summary(x: torch.Tensor, stats: dict) -> torch.Tensor:
    return (_tactile_summary_raw(x) - stats["mean"]) / stats["std"]


#: tactile_profiles: bins of the histogram of the peak-pressure image
PROFILE_BINS = 16


def _tactile_profiles_raw(x: torch.Tensor) -> torch.Tensor:
    """Features that do not move when the object lands on other sensels: the peak image's
    row and column sums sorted by size, its pressure histogram and contact area, and the
    total pressure over time (the grasps of one object rarely share an array, the shape of
    the contact and its force do)."""
    u = x / TACTILE_FULL_SCALE
    peak = u.amax(1)  # (n, 28, 50)
    cols = peak.sum(1).sort(1, descending=True).values / 5
    rows = peak.sum(2).sort(1, descending=True).values / 5
    force = u.sum((2, 3)) / 100
    contact = peak > 0.02
    edges = torch.linspace(0, 1, PROFILE_BINS + 1)
    idx = torch.bucketize(peak.clamp(0, 1 - 1e-6), edges[1:-1])
    hist = (
        torch.zeros(len(x), PROFILE_BINS).scatter_add_(
            1, idx.flatten(1), contact.flatten(1).float()
        )
        / contact[0].numel()
    )
    return torch.cat(
        [
            cols,
            rows,
            force,
            hist,
            contact.float().mean((1, 2))[:, None],
            peak.sum((1, 2))[:, None] / 100,
        ],
        1,
    )


def _tactile_profiles_fit(raw: torch.Tensor) -> dict[str, torch.Tensor]:
    f = _tactile_profiles_raw(raw)
    return {"mean": f.mean(0), "std": f.std(0).clamp_min(1e-3)}


def _tactile_profiles(x: torch.Tensor, stats: dict) -> torch.Tensor:
    return (_tactile_profiles_raw(x) - stats["mean"]) / stats["std"]


#: length of the tactile_profiles feature vector
PROFILE_FEATURES = TACTILE_SHAPE[2] + TACTILE_SHAPE[1] + TACTILE_SHAPE[0] + PROFILE_BINS + 2


#: tactile_contact: a sensel is in contact above this share of full scale
CONTACT_THRESHOLD = 0.02


def _tactile_contact_raw(x: torch.Tensor) -> torch.Tensor:
    """Eight numbers that describe the contact patch of the peak-pressure image and do not
    change when the object lands elsewhere on the sensor or turned: its two principal spreads
    (sensels, from the pressure-weighted second moments) and their ratio, the total pressure,
    the contact area, the peak pressure, and the 90th percentile and mean of the pressure in
    contact. On the published data one object's placements differ in where the patch lies,
    much less in its size, shape and firmness."""
    u = x / TACTILE_FULL_SCALE
    peak = u.amax(1)  # (n, 28, 50)
    n, h, w = peak.shape
    total = peak.sum((1, 2))
    wgt = peak / total.clamp_min(1e-9)[:, None, None]
    yy = torch.arange(h, dtype=peak.dtype)[None, :, None]
    xx = torch.arange(w, dtype=peak.dtype)[None, None, :]
    my = (wgt * yy).sum((1, 2))[:, None, None]
    mx = (wgt * xx).sum((1, 2))[:, None, None]
    cyy = (wgt * (yy - my) ** 2).sum((1, 2))
    cxx = (wgt * (xx - mx) ** 2).sum((1, 2))
    cxy = (wgt * (yy - my) * (xx - mx)).sum((1, 2))
    mid, rad = (cyy + cxx) / 2, torch.sqrt(((cyy - cxx) / 2) ** 2 + cxy**2)
    minor, major = (mid - rad).clamp_min(0).sqrt(), (mid + rad).clamp_min(0).sqrt()
    contact = peak > CONTACT_THRESHOLD
    p90, mean = torch.zeros(n), torch.zeros(n)
    for i in range(n):  # quantiles of a ragged selection: one grasp at a time
        vals = peak[i][contact[i]]
        if len(vals):
            p90[i], mean[i] = torch.quantile(vals, 0.9), vals.mean()
    return torch.stack(
        [
            minor,
            major,
            minor / (major + 1e-9),
            total / 100,
            contact.sum((1, 2)) / 100,
            peak.amax((1, 2)),
            p90,
            mean,
        ],
        1,
    )


def _tactile_contact_fit(raw: torch.Tensor) -> dict[str, torch.Tensor]:
    f = _tactile_contact_raw(raw)
    return {"mean": f.mean(0), "std": f.std(0).clamp_min(1e-6)}


def _tactile_contact(x: torch.Tensor, stats: dict) -> torch.Tensor:
    return (_tactile_contact_raw(x) - stats["mean"]) / stats["std"]


#: length of the tactile_contact feature vector
CONTACT_FEATURES = 8


def _kin_minmax_fit(raw: torch.Tensor) -> dict[str, torch.Tensor]:
    lo = raw.amin((0, 1))
    hi = raw.amax((0, 1))
    return {"min": lo, "range": (hi - lo).clamp_min(1e-6)}


def _kin_minmax_joints(x: torch.Tensor, stats: dict) -> torch.Tensor:
    # 0..1 per joint like the published *_Norm files, then (joints, samples) as the paper feeds it
    return ((x - stats["min"]) / stats["range"]).transpose(1, 2)


def _kin_channels(x: torch.Tensor) -> torch.Tensor:
    a = x.transpose(1, 2)  # (n, 4, 41)
    v = torch.diff(a, dim=2, prepend=a[:, :, :1])
    return torch.cat([a, v], 1)


def _kin_velocity_fit(raw: torch.Tensor) -> dict[str, torch.Tensor]:
    c = _kin_channels(raw)
    mean = c.mean((0, 2))
    std = c.std((0, 2)).clamp_min(1e-6)
    # mirrored channels share statistics so that mirroring commutes with normalisation
    mean = (mean + mean[MIRROR_CHANNELS]) / 2
    std = (std + std[MIRROR_CHANNELS]) / 2
    return {"mean": mean[:, None], "std": std[:, None]}


def _kin_velocity(x: torch.Tensor, stats: dict) -> torch.Tensor:
    return (_kin_channels(x) - stats["mean"]) / stats["std"]


TRANSFORMS = {
    "tactile_unit": (_no_stats, _tactile_unit),
    "tactile_summary": (_tactile_summary_fit, _tactile_summary),
    "tactile_profiles": (_tactile_profiles_fit, _tactile_profiles),
    "tactile_contact": (_tactile_contact_fit, _tactile_contact),
    "kinesthetic_minmax_joints": (_kin_minmax_fit, _kin_minmax_joints),
    "kinesthetic_angles_velocity": (_kin_velocity_fit, _kin_velocity),
}
