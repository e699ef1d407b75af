"""The object catalog of the virtual gripper: the 36 objects of the published dataset, a
generic ``sponge`` and the calibration ``gauge``.

Names are the published dataset's folder names without the trailing underscore. The
parameters are physical (size, stiffness law, hysteresis, how the distal phalanx wraps)
but were *chosen* so that a full virtual squeeze lands where the published grasps do:
``size_mm`` gives the proximal angle at first contact through the finger geometry of
:mod:`haptic.virtual.gripper`, ``stiffness`` (N/mm^exponent) and ``max_compression_mm`` give
the closing travel at full PWM, ``wrap_deg`` the distal angles at contact and
``wrap_gain_deg_per_mm`` how much further the distal phalanx wraps as the object gives.
``pose_sd_deg`` and ``wrap_sd_deg`` are the grasp-to-grasp spread (the random pose), taken
from the spread of the published first samples. Objects of one family share the family's
contact-patch traits, so they confuse each other as in the paper (the four brick bags are
nearly identical). See docs/acquisition.md.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FamilyTraits:
    """What the contact patch on the Tekscan sensor looks like for a kind of object."""

    patch: str  #: disk, two_blobs, band, box, diffuse, parts
    rows: float  #: half-height of the patch at first contact (sensels)
    cols: float  #: half-width (sensels)
    growth_per_mm: float = 0.0  #: relative patch growth per mm of compression (soft objects)
    texture: float = 0.0  #: 0 smooth .. 1 rough (multiplicative pressure texture)
    parts: int = 0  #: loose parts in a bag, each its own small blob
    slips: float = 0.0  #: mean number of rearrangements of the parts during a squeeze
    inclusions: int = 0  #: hard inclusions inside a soft object
    pressure_gain: float = 1.0  #: how much of the finger force reaches the fixed finger's sensor


FAMILIES: dict[str, FamilyTraits] = {
    "sponge": FamilyTraits(
        "diffuse", 9.0, 16.0, growth_per_mm=0.012, texture=0.8, pressure_gain=0.8
    ),
    "sponge_tube": FamilyTraits(
        "band", 4.0, 14.0, growth_per_mm=0.03, texture=0.3, pressure_gain=1.6
    ),
    "sponge_inclusions": FamilyTraits(
        "diffuse", 9.0, 16.0, growth_per_mm=0.012, texture=0.6, inclusions=2, pressure_gain=0.45
    ),
    "ball": FamilyTraits("disk", 6.0, 6.0, growth_per_mm=0.02, texture=0.35, pressure_gain=1.4),
    "bottle": FamilyTraits("two_blobs", 3.5, 4.5, growth_per_mm=0.01, texture=0.2),
    "soft_bottle": FamilyTraits("two_blobs", 3.5, 5.0, growth_per_mm=0.02, texture=0.2),
    "bottle_rigid": FamilyTraits("two_blobs", 4.5, 6.5, texture=0.15, pressure_gain=1.6),
    "can": FamilyTraits("two_blobs", 5.0, 7.0, texture=0.15, pressure_gain=1.8),
    "brick_bag": FamilyTraits(
        "parts", 8.0, 14.0, texture=0.3, parts=6, slips=3.0, pressure_gain=1.3
    ),
    "parts_bag": FamilyTraits(
        "parts", 8.0, 12.0, texture=0.3, parts=10, slips=4.0, pressure_gain=1.6
    ),
    "box": FamilyTraits("box", 5.0, 9.0, growth_per_mm=0.005, texture=0.3, slips=1.0),
    "mouse": FamilyTraits("disk", 4.0, 8.0, growth_per_mm=0.005, texture=0.15, pressure_gain=1.2),
    "wheel": FamilyTraits("band", 2.5, 10.0, texture=0.2, pressure_gain=0.9),
    "pipe": FamilyTraits("band", 3.0, 16.0, growth_per_mm=0.02, texture=0.3, pressure_gain=1.3),
    "gauge": FamilyTraits("box", 3.0, 5.0),
}


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    family: str
    size_mm: float  #: width between the fingers and the fixed finger at first contact
    bias_deg: float  #: right minus left contact angle, halved (asymmetry of the shape)
    wrap_deg: tuple[float, float]  #: distal angles (left, right) when the fingers reach the object
    stiffness: float  #: N / mm^exponent
    exponent: float  #: of the force law F = stiffness * compression^exponent (before densification)
    max_compression_mm: float  #: the object densifies / bottoms out near this compression
    hysteresis: float  #: fraction of the peak compression that stays set while unloading
    wrap_gain_deg_per_mm: float
    pose_sd_deg: float
    wrap_sd_deg: float
    rigid_distal: bool = False  #: the calibration gauge holds the distal joint at wrap_deg exactly
    #: breakaway torque of the loaded, rested proximal gearbox (N m): how long the fingers
    #: stay put on the up ramp before they squeeze further (the contact onset)
    breakaway_nm: float = 0.2
    #: this object's share of the family's pressure gain (how hard it presses on the sensor)
    pressure_scale: float = 1.0

    @property
    def traits(self) -> FamilyTraits:
        return FAMILIES[self.family]


def _o(name: str, family: str, **kw) -> ObjectSpec:
    return ObjectSpec(name=name, family=family, **kw)


_PUBLISHED = [
    _o(
        "antiseptic_bottle",
        "bottle",
        size_mm=23.3,
        bias_deg=0.1,
        wrap_deg=(43.4, 41.6),
        stiffness=0.907,
        exponent=1.0,
        max_compression_mm=34.7,
        hysteresis=0.1,
        wrap_gain_deg_per_mm=0.44,
        pose_sd_deg=9.9,
        wrap_sd_deg=15.4,
    ),
    _o(
        "ball_l",
        "ball",
        size_mm=65.4,
        bias_deg=2.9,
        wrap_deg=(20.9, 21.0),
        stiffness=0.176,
        exponent=1.3,
        max_compression_mm=50.3,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.45,
        pose_sd_deg=2.9,
        wrap_sd_deg=7.1,
    ),
    _o(
        "basket_ball",
        "ball",
        size_mm=42.6,
        bias_deg=0.6,
        wrap_deg=(24.0, 24.9),
        stiffness=0.122,
        exponent=1.3,
        max_compression_mm=66.6,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.53,
        pose_sd_deg=7.0,
        wrap_sd_deg=15.7,
    ),
    _o(
        "beard_shampoo",
        "bottle",
        size_mm=30.5,
        bias_deg=0.6,
        wrap_deg=(42.6, 41.8),
        stiffness=1.167,
        exponent=1.0,
        max_compression_mm=27.0,
        hysteresis=0.1,
        wrap_gain_deg_per_mm=0.48,
        pose_sd_deg=5.6,
        wrap_sd_deg=13.4,
    ),
    _o(
        "body_gel",
        "soft_bottle",
        size_mm=22.2,
        bias_deg=0.2,
        wrap_deg=(28.8, 24.7),
        stiffness=0.598,
        exponent=1.0,
        max_compression_mm=37.2,
        hysteresis=0.15,
        wrap_gain_deg_per_mm=0.75,
        pose_sd_deg=8.7,
        wrap_sd_deg=14.6,
    ),
    _o(
        "coke_bottle",
        "bottle_rigid",
        size_mm=59.0,
        bias_deg=1.0,
        wrap_deg=(48.3, 47.0),
        stiffness=32.496,
        exponent=1.5,
        max_compression_mm=1.9,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.0,
        pose_sd_deg=1.4,
        wrap_sd_deg=7.5,
    ),
    _o(
        "constructable_green_brick",
        "brick_bag",
        size_mm=28.2,
        bias_deg=1.1,
        wrap_deg=(19.5, 15.1),
        stiffness=0.813,
        exponent=1.0,
        max_compression_mm=21.4,
        hysteresis=0.6,
        wrap_gain_deg_per_mm=0.99,
        pose_sd_deg=5.9,
        wrap_sd_deg=8.0,
    ),
    _o(
        "constructable_mixed_brick",
        "brick_bag",
        size_mm=29.4,
        bias_deg=0.8,
        wrap_deg=(18.6, 15.7),
        stiffness=0.822,
        exponent=1.0,
        max_compression_mm=21.2,
        hysteresis=0.6,
        wrap_gain_deg_per_mm=1.03,
        pose_sd_deg=5.2,
        wrap_sd_deg=8.6,
    ),
    _o(
        "constructable_red_brick",
        "brick_bag",
        size_mm=28.6,
        bias_deg=1.4,
        wrap_deg=(19.7, 18.9),
        stiffness=0.867,
        exponent=1.0,
        max_compression_mm=20.1,
        hysteresis=0.6,
        wrap_gain_deg_per_mm=0.92,
        pose_sd_deg=6.9,
        wrap_sd_deg=10.2,
    ),
    _o(
        "constructable_yellow_brick",
        "brick_bag",
        size_mm=31.2,
        bias_deg=0.1,
        wrap_deg=(18.0, 14.7),
        stiffness=0.883,
        exponent=1.0,
        max_compression_mm=19.7,
        hysteresis=0.6,
        wrap_gain_deg_per_mm=0.96,
        pose_sd_deg=7.1,
        wrap_sd_deg=9.9,
    ),
    _o(
        "energy_drink_can",
        "can",
        size_mm=64.7,
        bias_deg=1.2,
        wrap_deg=(45.9, 47.5),
        stiffness=7.462,
        exponent=1.5,
        max_compression_mm=5.0,
        hysteresis=0.4,
        wrap_gain_deg_per_mm=0.0,
        pose_sd_deg=2.3,
        wrap_sd_deg=9.7,
    ),
    _o(
        "flux_bottle",
        "bottle",
        size_mm=22.9,
        bias_deg=-0.3,
        wrap_deg=(49.1, 50.2),
        stiffness=1.616,
        exponent=1.0,
        max_compression_mm=19.5,
        hysteresis=0.1,
        wrap_gain_deg_per_mm=0.13,
        pose_sd_deg=13.3,
        wrap_sd_deg=14.6,
    ),
    _o(
        "gears_box",
        "box",
        size_mm=25.1,
        bias_deg=2.1,
        wrap_deg=(13.3, 14.6),
        stiffness=0.782,
        exponent=1.5,
        max_compression_mm=13.3,
        hysteresis=0.3,
        wrap_gain_deg_per_mm=2.59,
        pose_sd_deg=6.5,
        wrap_sd_deg=11.3,
    ),
    _o(
        "gorillas_ball",
        "ball",
        size_mm=35.0,
        bias_deg=-0.9,
        wrap_deg=(38.2, 36.8),
        stiffness=0.177,
        exponent=1.3,
        max_compression_mm=50.0,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.59,
        pose_sd_deg=6.5,
        wrap_sd_deg=14.1,
    ),
    _o(
        "grey_mouse",
        "mouse",
        size_mm=45.3,
        bias_deg=0.9,
        wrap_deg=(13.5, 8.2),
        stiffness=0.483,
        exponent=1.5,
        max_compression_mm=24.8,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=2.24,
        pose_sd_deg=3.8,
        wrap_sd_deg=8.9,
    ),
    _o(
        "mixed_nut",
        "parts_bag",
        size_mm=38.3,
        bias_deg=-1.2,
        wrap_deg=(33.9, 37.6),
        stiffness=2.497,
        exponent=1.0,
        max_compression_mm=6.0,
        hysteresis=0.7,
        wrap_gain_deg_per_mm=1.2,
        pose_sd_deg=6.8,
        wrap_sd_deg=12.2,
    ),
    _o(
        "mixed_washer",
        "parts_bag",
        size_mm=36.8,
        bias_deg=1.4,
        wrap_deg=(33.1, 34.4),
        stiffness=1.725,
        exponent=1.0,
        max_compression_mm=8.6,
        hysteresis=0.7,
        wrap_gain_deg_per_mm=1.11,
        pose_sd_deg=4.5,
        wrap_sd_deg=9.3,
    ),
    _o(
        "mouse",
        "mouse",
        size_mm=28.3,
        bias_deg=1.5,
        wrap_deg=(10.5, 14.8),
        stiffness=1.445,
        exponent=1.5,
        max_compression_mm=11.9,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=3.53,
        pose_sd_deg=4.2,
        wrap_sd_deg=15.4,
    ),
    _o(
        "nestea_bottle",
        "bottle",
        size_mm=59.5,
        bias_deg=0.8,
        wrap_deg=(33.3, 38.9),
        stiffness=1.329,
        exponent=1.0,
        max_compression_mm=23.7,
        hysteresis=0.1,
        wrap_gain_deg_per_mm=0.45,
        pose_sd_deg=1.8,
        wrap_sd_deg=8.9,
    ),
    _o(
        "nut_m10",
        "parts_bag",
        size_mm=35.9,
        bias_deg=1.2,
        wrap_deg=(29.4, 30.0),
        stiffness=2.672,
        exponent=1.0,
        max_compression_mm=5.6,
        hysteresis=0.7,
        wrap_gain_deg_per_mm=1.84,
        pose_sd_deg=6.1,
        wrap_sd_deg=14.6,
    ),
    _o(
        "nut_m6",
        "parts_bag",
        size_mm=32.3,
        bias_deg=1.3,
        wrap_deg=(21.3, 21.9),
        stiffness=1.912,
        exponent=1.0,
        max_compression_mm=7.8,
        hysteresis=0.7,
        wrap_gain_deg_per_mm=2.19,
        pose_sd_deg=7.6,
        wrap_sd_deg=14.3,
    ),
    _o(
        "nut_m8",
        "parts_bag",
        size_mm=32.9,
        bias_deg=2.7,
        wrap_deg=(15.5, 12.1),
        stiffness=2.251,
        exponent=1.0,
        max_compression_mm=6.6,
        hysteresis=0.7,
        wrap_gain_deg_per_mm=2.95,
        pose_sd_deg=4.9,
        wrap_sd_deg=10.7,
    ),
    _o(
        "rivets_box",
        "box",
        size_mm=21.4,
        bias_deg=0.4,
        wrap_deg=(6.0, 8.4),
        stiffness=0.37,
        exponent=1.5,
        max_compression_mm=21.9,
        hysteresis=0.3,
        wrap_gain_deg_per_mm=2.28,
        pose_sd_deg=4.1,
        wrap_sd_deg=6.8,
    ),
    _o(
        "roll_wheel",
        "wheel",
        size_mm=31.8,
        bias_deg=1.1,
        wrap_deg=(32.1, 31.7),
        stiffness=98.892,
        exponent=1.5,
        max_compression_mm=0.9,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.0,
        pose_sd_deg=1.6,
        wrap_sd_deg=12.2,
    ),
    _o(
        "rubber_pipe",
        "pipe",
        size_mm=21.6,
        bias_deg=-1.3,
        wrap_deg=(12.0, 19.1),
        stiffness=0.661,
        exponent=1.0,
        max_compression_mm=33.6,
        hysteresis=0.1,
        wrap_gain_deg_per_mm=1.28,
        pose_sd_deg=7.4,
        wrap_sd_deg=10.2,
    ),
    _o(
        "soda_can",
        "can",
        size_mm=65.2,
        bias_deg=1.4,
        wrap_deg=(41.1, 41.0),
        stiffness=11.912,
        exponent=1.5,
        max_compression_mm=3.7,
        hysteresis=0.4,
        wrap_gain_deg_per_mm=0.63,
        pose_sd_deg=1.5,
        wrap_sd_deg=9.7,
    ),
    _o(
        "sponge_rough",
        "sponge",
        size_mm=30.0,
        bias_deg=1.0,
        wrap_deg=(3.6, 5.1),
        stiffness=0.364,
        exponent=1.0,
        max_compression_mm=37.2,
        hysteresis=0.2,
        wrap_gain_deg_per_mm=0.85,
        pose_sd_deg=2.2,
        wrap_sd_deg=3.2,
    ),
    _o(
        "sponge_rough_inclusions",
        "sponge_inclusions",
        size_mm=27.8,
        bias_deg=0.9,
        wrap_deg=(1.3, 2.8),
        stiffness=0.511,
        exponent=1.0,
        max_compression_mm=29.1,
        hysteresis=0.2,
        wrap_gain_deg_per_mm=1.02,
        pose_sd_deg=2.3,
        wrap_sd_deg=2.1,
    ),
    _o(
        "sponge_scrunchy",
        "sponge",
        size_mm=28.1,
        bias_deg=1.2,
        wrap_deg=(17.8, 18.3),
        stiffness=0.316,
        exponent=1.0,
        max_compression_mm=42.9,
        hysteresis=0.2,
        wrap_gain_deg_per_mm=0.95,
        pose_sd_deg=7.6,
        wrap_sd_deg=10.9,
    ),
    _o(
        "sponge_smooth",
        "sponge",
        size_mm=35.0,
        bias_deg=1.0,
        wrap_deg=(19.1, 16.3),
        stiffness=0.325,
        exponent=1.0,
        max_compression_mm=41.7,
        hysteresis=0.2,
        wrap_gain_deg_per_mm=0.48,
        pose_sd_deg=2.1,
        wrap_sd_deg=4.9,
    ),
    _o(
        "sponge_smooth_inclusions",
        "sponge_inclusions",
        size_mm=31.8,
        bias_deg=0.7,
        wrap_deg=(14.0, 14.6),
        stiffness=0.492,
        exponent=1.0,
        max_compression_mm=30.2,
        hysteresis=0.2,
        wrap_gain_deg_per_mm=0.7,
        pose_sd_deg=3.7,
        wrap_sd_deg=7.4,
    ),
    _o(
        "sponge_tube",
        "sponge_tube",
        size_mm=37.0,
        bias_deg=0.6,
        wrap_deg=(32.6, 36.7),
        stiffness=1.025,
        exponent=1.0,
        max_compression_mm=17.0,
        hysteresis=0.2,
        wrap_gain_deg_per_mm=1.34,
        pose_sd_deg=6.8,
        wrap_sd_deg=15.9,
    ),
    _o(
        "sunscreen_lotion",
        "soft_bottle",
        size_mm=23.5,
        bias_deg=0.5,
        wrap_deg=(13.6, 11.2),
        stiffness=1.473,
        exponent=1.0,
        max_compression_mm=15.1,
        hysteresis=0.15,
        wrap_gain_deg_per_mm=1.73,
        pose_sd_deg=5.1,
        wrap_sd_deg=8.8,
    ),
    _o(
        "tennis_ball",
        "ball",
        size_mm=51.6,
        bias_deg=-0.3,
        wrap_deg=(28.7, 27.5),
        stiffness=0.329,
        exponent=1.3,
        max_compression_mm=31.0,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.83,
        pose_sd_deg=5.9,
        wrap_sd_deg=14.2,
    ),
    _o(
        "water_bottle",
        "soft_bottle",
        size_mm=47.1,
        bias_deg=1.1,
        wrap_deg=(41.5, 44.0),
        stiffness=0.934,
        exponent=1.0,
        max_compression_mm=23.8,
        hysteresis=0.15,
        wrap_gain_deg_per_mm=0.19,
        pose_sd_deg=3.1,
        wrap_sd_deg=8.5,
    ),
    _o(
        "world_ball",
        "ball",
        size_mm=42.9,
        bias_deg=0.8,
        wrap_deg=(33.4, 34.4),
        stiffness=0.081,
        exponent=1.3,
        max_compression_mm=90.9,
        hysteresis=0.05,
        wrap_gain_deg_per_mm=0.32,
        pose_sd_deg=5.2,
        wrap_sd_deg=9.7,
    ),
]

#: the gauge of ``haptic calibrate``: rigid, holds both distal joints at exactly 45 deg
GAUGE_DEG = 45.0

CATALOG: dict[str, ObjectSpec] = {o.name: o for o in _PUBLISHED}
CATALOG["sponge"] = _o(
    "sponge",
    "sponge",
    size_mm=32.0,
    bias_deg=0.8,
    wrap_deg=(12.0, 11.0),
    stiffness=0.35,
    exponent=1.0,
    max_compression_mm=40.0,
    hysteresis=0.2,
    wrap_gain_deg_per_mm=0.7,
    pose_sd_deg=3.0,
    wrap_sd_deg=5.0,
)
CATALOG["gauge"] = _o(
    "gauge",
    "gauge",
    size_mm=40.0,
    bias_deg=0.0,
    wrap_deg=(GAUGE_DEG, GAUGE_DEG),
    stiffness=200.0,
    exponent=1.0,
    max_compression_mm=2.0,
    hysteresis=0.0,
    wrap_gain_deg_per_mm=0.0,
    pose_sd_deg=0.0,
    wrap_sd_deg=0.0,
    rigid_distal=True,
)

#: the published dataset's objects, in its order
PUBLISHED_NAMES = tuple(o.name for o in _PUBLISHED)
