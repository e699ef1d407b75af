"""Training one modality's classifier: inputs, network, optimiser, schedule, early stopping.

:class:`ModalityClassifier` is the unit that evaluation, ``haptic train`` and model bundles
share: an input transform fitted on the training grasps, one or more networks (an ensemble of
seeds), and the class names. Its whole state is tensors plus plain values.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ..errors import ModelError
from .inputs import MIRROR_CHANNELS, InputTransform
from .models import build

#: progress(stage, done, total): called after every epoch
Progress = Callable[[str, int, int], None]
DEVICES = ("cpu", "cuda", "auto")
#: where networks train; the networks return to the CPU after training, so a bundle saved
#: from a GPU run loads anywhere and prediction runs on the CPU unless a device is set
_device = torch.device("cpu")


def set_device(name: str) -> torch.device:
    """``cpu``, ``cuda`` (an error where there is none) or ``auto`` (cuda when present)."""
    global _device
    if name not in DEVICES:
        raise ModelError(f"unknown device {name!r}", hint="use cpu, cuda or auto")
    if name == "cuda" and not torch.cuda.is_available():
        raise ModelError(
            "--device cuda: torch sees no CUDA GPU on this machine",
            hint="use --device cpu (or auto), or install a CUDA build of torch",
        )
    _device = torch.device(
        "cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu"
    )
    return _device


def current_device() -> torch.device:
    return _device


@dataclass(frozen=True)
class TrainConfig:
    """How one network is trained (a preset holds one per network)."""

    lr: float = 1e-3
    epochs: int = 30
    batch_size: int = 16
    optimizer: str = "adam"  #: "adam" (Keras epsilon 1e-7) or "adamw"
    weight_decay: float = 0.0
    schedule: str = "constant"  #: "constant" or "onecycle" (per batch)
    label_smoothing: float = 0.0
    early_stopping_patience: int = 0  #: 0: no early stopping; else epochs without val-loss gain
    restore_best: bool = False  #: keep the weights of the best validation epoch
    mirror: bool = False  #: kinesthetic: random left/right mirroring in training, averaged at test
    time_shift: int = 0  #: kinesthetic: shift each batch by up to this many samples (edge-padded)
    pixel_shift: int = 0  #: tactile images: roll each batch by up to this many cells per axis
    tta_shifts: int = 0  #: kinesthetic: also average the posteriors over shifts up to this
    noise_std: float = 0.0  #: additive Gaussian noise on normalised inputs (training only)
    scale_std: float = 0.0  #: per-channel multiplicative jitter (training only)
    #: at least this many optimiser steps per object (more epochs when there are few training
    #: grasps per object, so that 5 grasps per object train as long as 15 do)
    min_steps_per_class: float = 0.0
    ensemble: int = 1  #: networks trained from different seeds, posteriors averaged
    #: share of the training grasps of each batch cut to a random prefix of the squeeze
    #: (held at its last step, as :mod:`.anytime` scores prefixes), so a prefix scores well
    prefix_share: float = 0.0
    prefix_min: float = 0.1  #: the shortest prefix drawn, as a share of the squeeze

    def to_dict(self) -> dict:
        d = asdict(self)
        # written only when set: the configs of earlier bundles (the shipped lhf included)
        # and of the presets that do not use them stay as they were
        for key in _LATER_FIELDS:
            if d[key] == getattr(TrainConfig, key):
                del d[key]
        return d


_LATER_FIELDS = ("prefix_share", "prefix_min")


@dataclass
class FitHistory:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_accuracy: list[float] = field(default_factory=list)
    best_epoch: int = -1


def make_optimizer(cfg: TrainConfig, params) -> torch.optim.Optimizer:
    if cfg.optimizer == "adam":
        # Keras' Adam epsilon is 1e-7 (torch's default is 1e-8)
        return torch.optim.Adam(params, lr=cfg.lr, eps=1e-7, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=cfg.lr, eps=1e-7, weight_decay=cfg.weight_decay)
    raise ModelError(f"unknown optimizer {cfg.optimizer!r}", hint="use adam or adamw")


def _batches(n: int, batch_size: int, gen: torch.Generator) -> list[torch.Tensor]:
    perm = torch.randperm(n, generator=gen)
    out = [perm[i : i + batch_size] for i in range(0, n, batch_size)]
    # batch norm cannot train on a batch of one; fold a lone last grasp into the batch before
    if len(out) > 1 and len(out[-1]) == 1:
        last = out.pop()
        out[-1] = torch.cat([out[-1], last])
    return out


def _shift(x: torch.Tensor, k: int) -> torch.Tensor:
    """Shift along the last (time) axis by ``k`` samples, repeating the edge sample."""
    if k > 0:
        return torch.cat([x[..., :1].expand(*x.shape[:-1], k), x[..., :-k]], -1)
    if k < 0:
        return torch.cat([x[..., -k:], x[..., -1:].expand(*x.shape[:-1], -k)], -1)
    return x


def _augment(x: torch.Tensor, cfg: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    if cfg.mirror:
        flip = torch.rand(x.shape[0], generator=gen) < 0.5
        x = torch.where(flip.view(-1, *([1] * (x.dim() - 1))), x[:, MIRROR_CHANNELS], x)
    if cfg.time_shift:
        k = int(torch.randint(-cfg.time_shift, cfg.time_shift + 1, (1,), generator=gen))
        # the squeeze window's start is only known to a sample or two; the class is not
        x = _shift(x, k)
    if cfg.pixel_shift and x.dim() == 4:
        # the object never lands on exactly the same sensels twice
        dy, dx = (
            int(v)
            for v in torch.randint(-cfg.pixel_shift, cfg.pixel_shift + 1, (2,), generator=gen)
        )
        x = torch.roll(x, (dy, dx), (2, 3))
    if cfg.noise_std:
        x = x + cfg.noise_std * torch.randn(x.shape, generator=gen)
    if cfg.scale_std:
        x = x * (
            1
            + cfg.scale_std
            * torch.randn(x.shape[0], x.shape[1], *([1] * (x.dim() - 2)), generator=gen)
        )
    return x


def fit_network(
    net: nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    cfg: TrainConfig,
    *,
    seed: int,
    x_val: torch.Tensor | None = None,
    y_val: torch.Tensor | None = None,
    progress: Progress | None = None,
    stage: str = "",
    batch_inputs: Callable[[torch.Tensor, torch.Generator], torch.Tensor] | None = None,
) -> FitHistory:
    """Train ``net`` in place on prepared inputs ``x`` and class indices ``y``.
    ``batch_inputs(idx, gen)``: a batch's inputs made afresh from the raw grasps (random
    prefixes), in place of ``x[idx]``."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)  # on the CPU: the same draws on every device
    dev = current_device()
    net.to(dev)
    opt = make_optimizer(cfg, net.parameters())
    steps_per_epoch = len(_batches(len(x), cfg.batch_size, torch.Generator().manual_seed(0)))
    min_steps = math.ceil(cfg.min_steps_per_class * int(torch.unique(y).numel()))
    if cfg.epochs * steps_per_epoch < min_steps:
        cfg = replace(cfg, epochs=math.ceil(min_steps / steps_per_epoch))
    sched = None
    if cfg.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch
        )
    elif cfg.schedule != "constant":
        raise ModelError(f"unknown schedule {cfg.schedule!r}", hint="use constant or onecycle")
    hist = FitHistory()
    best_loss, best_state, stale = math.inf, None, 0
    has_val = x_val is not None and len(x_val) > 0
    for epoch in range(cfg.epochs):
        net.train()
        total, count = 0.0, 0
        for idx in _batches(len(x), cfg.batch_size, gen):
            xb = x[idx] if batch_inputs is None else batch_inputs(idx, gen)
            xb = _augment(xb, cfg, gen).to(dev)
            yb = y[idx].to(dev)
            out = net(xb)
            if out.dim() == 3:  # an ensemble in one module: each member's own loss
                loss = (
                    F.cross_entropy(
                        out.reshape(-1, out.shape[2]),
                        yb.repeat_interleave(out.shape[1]),
                        label_smoothing=cfg.label_smoothing,
                    )
                    * out.shape[1]
                )
            else:
                loss = F.cross_entropy(out, yb, label_smoothing=cfg.label_smoothing)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        hist.train_loss.append(total / count)
        if has_val:
            logits = _logits(net, x_val, cfg)
            vloss = float(F.cross_entropy(logits, y_val))
            hist.val_loss.append(vloss)
            hist.val_accuracy.append(float((logits.argmax(1) == y_val).float().mean()))
            if vloss < best_loss - 1e-6:
                best_loss, stale, hist.best_epoch = vloss, 0, epoch
                if cfg.restore_best:
                    best_state = copy.deepcopy(net.state_dict())
            else:
                stale += 1
        if progress is not None:
            progress(stage, epoch + 1, cfg.epochs)
        if cfg.early_stopping_patience and has_val and stale >= cfg.early_stopping_patience:
            if progress is not None:
                progress(stage, cfg.epochs, cfg.epochs)
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    net.to("cpu")
    return hist


def _member_mean(logits: torch.Tensor) -> torch.Tensor:
    p = logits.softmax(-1)
    return p.mean(1) if p.dim() == 3 else p


def _logits(net: nn.Module, x: torch.Tensor, cfg: TrainConfig, batch: int = 256) -> torch.Tensor:
    """Eval-mode log-posteriors (log-softmax), averaged over the mirror when trained with it."""
    was_training = net.training
    net.eval()
    dev = next(net.parameters()).device
    outs = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            xb = x[i : i + batch].to(dev)
            views = [xb] if not cfg.mirror else [xb, xb[:, MIRROR_CHANNELS]]
            views = [
                _shift(v, k) for k in range(-cfg.tta_shifts, cfg.tta_shifts + 1) for v in views
            ]
            # all views in one forward call: one grasp costs one batched pass, not many
            p = _member_mean(net(torch.cat(views))).reshape(len(views), len(xb), -1).mean(0)
            outs.append(p.cpu())
    net.train(was_training)
    p = torch.cat(outs) if outs else torch.zeros(0, 0)
    return torch.log(p.clamp_min(1e-30))


class ModalityClassifier:
    """One modality's classifier: transform + network(s) + class names."""

    def __init__(
        self, modality: str, arch: str, hparams: dict, transform: str, config: TrainConfig
    ) -> None:
        self.modality = modality
        self.arch = arch
        self.hparams = dict(hparams)
        self.transform = InputTransform(transform)
        self.config = config
        self.classes: list[str] = []
        self.nets: list[nn.Module] = []
        self.histories: list[FitHistory] = []

    def fit(
        self,
        raw: np.ndarray,
        labels: Sequence[str],
        *,
        seed: int,
        val_mask: np.ndarray | None = None,
        progress: Progress | None = None,
        stage: str | None = None,
    ) -> ModalityClassifier:
        labels = np.asarray(labels, dtype=str)
        if len(raw) != len(labels) or len(raw) == 0:
            raise ModelError(
                f"{self.modality}: {len(raw)} grasps and {len(labels)} labels to train on"
            )
        val_mask = np.zeros(len(raw), bool) if val_mask is None else np.asarray(val_mask, bool)
        self.classes = sorted(set(labels.tolist()))
        if len(self.classes) < 2:
            raise ModelError(
                f"{self.modality}: training needs at least two objects, got {self.classes}"
            )
        index = {c: i for i, c in enumerate(self.classes)}
        y_all = torch.tensor([index[c] for c in labels])
        train = ~val_mask
        self.transform.fit(raw[train])
        x_all = self.transform(raw)
        x, y = x_all[train], y_all[train]
        xv, yv = x_all[val_mask], y_all[val_mask]
        self.nets, self.histories = [], []
        torch.manual_seed(seed)
        for k in range(self.config.ensemble):
            torch.manual_seed(seed + 7919 * k)
            net = build(self.arch, len(self.classes), **self.hparams)
            nearest = hasattr(net, "memorise")
            if nearest:  # a nearest-neighbour network keeps its training grasps
                net.memorise(x, y)
            name = stage or self.modality
            if self.config.ensemble > 1:
                name = f"{name}, ensemble member {k + 1} of {self.config.ensemble}"
            hist = fit_network(
                net,
                x,
                y,
                self.config,
                seed=seed + 7919 * k,
                x_val=xv,
                y_val=yv,
                progress=progress,
                stage=name,
                batch_inputs=None if nearest else self._prefix_batches(raw[train]),
            )
            if nearest and self.config.prefix_share:
                # the prefixes join the memory only now: had its temperature been fitted
                # with them there, a grasp would have matched its own prefixes (close, not
                # identical, so not excluded) and the temperature would make it overconfident
                net.memorise(*self._memory(raw[train], x, y))
            self.nets.append(net)
            self.histories.append(hist)
        return self

    def _memory(self, raw: np.ndarray, x: torch.Tensor, y: torch.Tensor):
        """What a nearest-neighbour network keeps: the training grasps, and with
        ``config.prefix_share`` also their prefixes at every tenth of the squeeze from
        ``prefix_min`` on, so a prefix finds the prefixes of its object."""
        if not self.config.prefix_share:
            return x, y
        from .prefixes import FRACTIONS, prefix_steps

        steps = raw.shape[1]
        xs, ys = [x], [y]
        for f in FRACTIONS:
            k = prefix_steps(f, steps)
            if f >= self.config.prefix_min - 1e-9 and k < steps:
                from .prefixes import hold_pad

                xs.append(self.transform(hold_pad(raw, k)))
                ys.append(y)
        return torch.cat(xs), torch.cat(ys)

    def _prefix_batches(self, raw: np.ndarray):
        """None, or a maker of batches with ``config.prefix_share`` of their grasps cut to
        a random prefix (from ``prefix_min`` of the squeeze to all of it)."""
        cfg = self.config
        if not cfg.prefix_share:
            return None
        from .prefixes import hold_pad

        steps = raw.shape[1]
        lo = int(math.floor(cfg.prefix_min * (steps - 1))) + 1

        def make(idx: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
            n = len(idx)
            cut = torch.rand(n, generator=gen) < cfg.prefix_share
            k = torch.randint(lo, steps + 1, (n,), generator=gen)
            k = torch.where(cut, k, torch.full((n,), steps)).numpy()
            return self.transform(hold_pad(raw[idx.numpy()], k))

        return make

    def predict_proba(self, raw: np.ndarray) -> np.ndarray:
        """(n, len(classes)) posteriors, float64, rows summing to 1."""
        if not self.nets:
            raise ModelError(f"{self.modality} classifier is not trained")
        x = self.transform(raw)
        for net in self.nets:
            net.to(current_device())
        p = sum(_logits(net, x, self.config).exp() for net in self.nets) / len(self.nets)
        p = p.double().numpy()
        return p / p.sum(1, keepdims=True)

    # --- state: tensors and plain values only (see bundle.py) ---------------------------
    def state(self) -> dict:
        return {
            "modality": self.modality,
            "arch": self.arch,
            "hparams": dict(self.hparams),
            "transform": self.transform.name,
            "transform_state": self.transform.state(),
            "config": self.config.to_dict(),
            "classes": list(self.classes),
            "nets": [
                {k: v.detach().cpu().clone() for k, v in n.state_dict().items()} for n in self.nets
            ],
        }

    @classmethod
    def from_state(cls, st: dict) -> ModalityClassifier:
        try:
            out = cls(
                st["modality"],
                st["arch"],
                st["hparams"],
                st["transform"],
                TrainConfig(**st["config"]),
            )
            out.transform.load_state(st["transform_state"])
            out.classes = [str(c) for c in st["classes"]]
            for sd in st["nets"]:
                net = build(out.arch, len(out.classes), **out.hparams)
                net.load_state_dict(sd)
                net.eval()
                out.nets.append(net)
        except (KeyError, TypeError, RuntimeError) as exc:
            raise ModelError(
                f"model bundle: the {st.get('modality', '?')} classifier is damaged "
                f"({type(exc).__name__}: {exc})"
            ) from None
        return out
