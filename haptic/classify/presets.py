"""Named training recipes: ``paper`` (the published method) and ``default`` (cheap and better).

See docs/results.md for what ``default`` changes and the figures of both.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from ..errors import UsageError, did_you_mean
from .inputs import CONTACT_FEATURES, PROFILE_FEATURES
from .train import TrainConfig


@dataclass(frozen=True)
class NetworkSpec:
    arch: str
    transform: str
    config: TrainConfig
    hparams: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Preset:
    name: str
    tactile: NetworkSpec
    kinesthetic: NetworkSpec
    fusion: TrainConfig
    fusion_hidden: int = 64
    #: per object, the share of a network's training grasps held out for validation
    val_fraction: float = 0.2
    #: the neural arm: this share of the training grasps trains the fusion network, the rest
    #: the two base networks (the paper: 5 of 15)
    fusion_fraction: float = 1 / 3
    #: the neural arm's base networks: ensemble size (None: as the Bayesian arm's)
    neural_arm_ensemble: int | None = None
    #: the neural arm's base networks: ``TrainConfig.min_steps_per_class`` (None: as the
    #: Bayesian arm's)
    neural_arm_min_steps: float | None = None
    #: BayesianFusion prior: "uniform" or "frequency"
    prior: str = "uniform"
    description: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        # each network's config as TrainConfig.to_dict writes it (fields added later only
        # when set), so the shipped bundles' preset_config still equals their preset's
        for key in ("tactile", "kinesthetic"):
            d[key]["config"] = getattr(self, key).config.to_dict()
        d["fusion"] = self.fusion.to_dict()
        return d


PAPER = Preset(
    name="paper",
    tactile=NetworkSpec(
        "tactile_convlstm", "tactile_unit", TrainConfig(lr=1e-4, epochs=30, batch_size=16)
    ),
    kinesthetic=NetworkSpec(
        "kinesthetic_lstm",
        "kinesthetic_minmax_joints",
        TrainConfig(lr=1e-5, epochs=700, batch_size=16),
    ),
    fusion=TrainConfig(lr=1e-4, epochs=200, batch_size=16),
    description="Pastor et al. 2021: ConvLSTM 30 epochs, LSTM 1000-100 700 epochs, fusion MLP "
    "200 epochs, Adam, batch 16, 20 % validation",
)

#: a tactile CNN over the max/mean images, which learns where the
#: contact lies on the sensor (99 % when test grasps have copies in training, 42 % when not)
CNN = Preset(
    name="cnn",
    tactile=NetworkSpec(
        "tactile_cnn",
        "tactile_summary",
        TrainConfig(
            lr=3e-3,
            epochs=30,
            batch_size=32,
            optimizer="adamw",
            weight_decay=1e-2,
            schedule="onecycle",
            label_smoothing=0.1,
            pixel_shift=1,
            ensemble=2,
            min_steps_per_class=15.0,
        ),
        {"width_mult": 24, "dropout": 0.2},
    ),
    kinesthetic=NetworkSpec(
        "kinesthetic_conv1d",
        "kinesthetic_angles_velocity",
        TrainConfig(
            lr=5e-3,
            epochs=45,
            batch_size=64,
            optimizer="adamw",
            weight_decay=1e-2,
            # 0.2, not 0.1: softer kinesthetic posteriors cost the Bayesian product less
            # when they are wrong (tuning splits 100-102: +0.3 points with 5 grasps
            # per object, no change with 15)
            schedule="onecycle",
            label_smoothing=0.2,
            mirror=True,
            time_shift=2,
            noise_std=0.05,
            scale_std=0.1,
            ensemble=2,
            tta_shifts=2,
            min_steps_per_class=11.12,
        ),
        {"width": 64, "dropout": 0.3},
    ),
    fusion=TrainConfig(
        lr=3e-3,
        epochs=100,
        batch_size=16,
        optimizer="adamw",
        weight_decay=1e-2,
        schedule="onecycle",
    ),
    val_fraction=0.0,
    neural_arm_ensemble=1,
    neural_arm_min_steps=0.0,
    description="per-channel normalisation, small CNNs, AdamW + one-cycle, left/right mirror "
    "and time-shift augmentation; all training grasps train (fixed schedule)",
)

#: ``cnn`` with a tactile network that generalises across distinct arrays: an MLP over
#: features that do not move with the object's place on the sensor (for the grouped split)
INVARIANT = replace(
    CNN,
    name="invariant",
    tactile=NetworkSpec(
        "tactile_mlp",
        "tactile_profiles",
        TrainConfig(
            lr=3e-3,
            epochs=60,
            batch_size=32,
            optimizer="adamw",
            weight_decay=1e-2,
            schedule="onecycle",
            label_smoothing=0.1,
            noise_std=0.1,
            ensemble=2,
            min_steps_per_class=15.0,
        ),
        {"in_features": PROFILE_FEATURES, "hidden": 64, "dropout": 0.3},
    ),
    description="cnn, with the tactile CNN replaced by an MLP over sorted row/column "
    "profiles, pressure histogram and force over time of the tactile frames",
)


def _nearest(transform: str, **hparams) -> NetworkSpec:
    """Soft nearest neighbours over a feature transform: only the temperature trains."""
    return NetworkSpec(
        "tactile_nearest",
        transform,
        TrainConfig(lr=0.05, epochs=5, batch_size=64, optimizer="adam", ensemble=1),
        hparams,
    )


#: ``cnn`` with soft nearest neighbours over the same shift-invariant tactile features
NEAREST = replace(
    CNN,
    name="nearest",
    tactile=_nearest("tactile_profiles", in_features=PROFILE_FEATURES),
    description="cnn, with the tactile CNN replaced by soft nearest neighbours over sorted "
    "row/column profiles, pressure histogram and force over time (only the "
    "temperature is learned; a grasp never matches its own array in training)",
)

#: ``cnn`` with soft nearest neighbours over eight descriptors of the contact
#: patch (its spreads, area and pressures), probabilities floored for the Bayesian product.
#: Under the grouped split (arrays never seen in training) it recognises 66 % where the CNN
#: recognises 36 % (tuning splits 100-101, docs/results.md)
DEFAULT = replace(
    CNN,
    name="default",
    tactile=_nearest("tactile_contact", in_features=CONTACT_FEATURES, floor=0.05, pool="max"),
    description="tactile: soft nearest neighbours over the contact patch's principal spreads, "
    "area and pressures (a class scores by its nearest training grasp; only the temperature "
    "is learned; probabilities mixed 5 % with uniform); kinesthetic: a small 1-D CNN with left/right mirror and time-shift "
    "augmentation, AdamW + one-cycle; all training grasps train (fixed schedule)",
)


def _prefixes(spec: NetworkSpec, share: float) -> NetworkSpec:
    return replace(spec, config=replace(spec.config, prefix_share=share, prefix_min=0.1))


#: ``default`` trained to score prefixes of the squeeze (``evaluate --anytime``, ``collect
#: --stop-when-sure``): half of each kinesthetic batch is cut to a random prefix, and the
#: tactile neighbours keep every training grasp's prefixes too
ANYTIME = replace(
    DEFAULT,
    name="anytime",
    tactile=_prefixes(DEFAULT.tactile, 1.0),
    kinesthetic=_prefixes(DEFAULT.kinesthetic, 0.5),
    description="default, trained on prefixes of the squeeze as well: half of each "
    "kinesthetic batch cut to a random prefix (10-100 % of the squeeze, held at its last "
    "step), the tactile neighbours keeping each training grasp's prefixes at every tenth",
)

PRESETS = {p.name: p for p in (PAPER, DEFAULT, CNN, INVARIANT, NEAREST, ANYTIME)}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise UsageError(
            f"unknown preset {name!r}{did_you_mean(name, PRESETS)}",
            hint=f"use one of: {', '.join(PRESETS)}",
        ) from None
