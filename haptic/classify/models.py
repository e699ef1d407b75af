"""The networks: the paper's three (faithful to the original Keras defaults) and cheaper ones.

Every network maps a batch of *prepared* inputs (see :mod:`haptic.classify.inputs`) to class
logits; the softmax is applied by the caller, so training can use the numerically stable
``cross_entropy`` on logits, which is what Keras' softmax + categorical cross-entropy computes.

Paper networks (Pastor et al., RA-L 2021):

* :class:`TactileConvLSTM`: one ConvLSTM layer (8 filters, 5 x 5, same padding, tanh,
  recurrent activation hard_sigmoid), flatten, linear to N classes.
* :class:`KinestheticLSTM`: LSTM 1000 -> LSTM 100 -> linear N, with the 4 joints as the time
  axis and the 41 samples as the features, as the original feeds them.
* :class:`FusionMLP`: 2N -> 64 -> 64 -> N with ReLU.

Own designs (the ``default`` preset):

* :class:`TactileCNN`: a two-block CNN on the temporal max and mean of the pressure images.
* :class:`KinestheticConv1D`: a 1-D CNN over the 41 time steps with angles and velocities as
  channels, global mean+max pooling.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def hard_sigmoid(x: torch.Tensor) -> torch.Tensor:
    """Keras 2's ``hard_sigmoid``: clip(0.2 x + 0.5, 0, 1) (the ConvLSTM2D default)."""
    return torch.clamp(0.2 * x + 0.5, 0.0, 1.0)


def _keras_linear(layer: nn.Linear) -> nn.Linear:
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class ConvLSTM2D(nn.Module):
    """Keras-style ConvLSTM2D returning the last hidden state (return_sequences=False).

    Separate input and recurrent kernels so that each gets Keras' initialiser: glorot-uniform
    for the input kernel, orthogonal for the recurrent one, zero bias except the forget gate
    (``unit_forget_bias=True``: 1).
    """

    def __init__(self, in_channels: int, filters: int, kernel_size: int = 5) -> None:
        super().__init__()
        pad = kernel_size // 2
        self.filters = filters
        self.conv_x = nn.Conv2d(in_channels, 4 * filters, kernel_size, padding=pad, bias=True)
        self.conv_h = nn.Conv2d(filters, 4 * filters, kernel_size, padding=pad, bias=False)
        nn.init.xavier_uniform_(self.conv_x.weight)
        # Keras' Orthogonal flattens all but the output axis; torch's flattens all but the first.
        # Both leave the (4F) x (F k k) matrix orthogonal.
        nn.init.orthogonal_(self.conv_h.weight)
        with torch.no_grad():
            self.conv_x.bias.zero_()
            self.conv_x.bias[filters : 2 * filters] = 1.0  # gate order i, f, c, o as Keras

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (batch, time, channels, height, width)
        b, t, _, h, w = x.shape
        hid = x.new_zeros(b, self.filters, h, w)
        cell = x.new_zeros(b, self.filters, h, w)
        gx_all = self.conv_x(x.reshape(b * t, *x.shape[2:])).reshape(b, t, 4 * self.filters, h, w)
        for k in range(t):
            gates = gx_all[:, k] + self.conv_h(hid)
            i, f, g, o = gates.chunk(4, dim=1)
            i, f, o = hard_sigmoid(i), hard_sigmoid(f), hard_sigmoid(o)
            cell = f * cell + i * torch.tanh(g)
            hid = o * torch.tanh(cell)
        return hid


class TactileConvLSTM(nn.Module):
    """The paper's tactile network: ConvLSTM(8, 5x5, same) -> flatten -> linear N."""

    def __init__(
        self,
        n_classes: int,
        height: int = 28,
        width: int = 50,
        filters: int = 8,
        kernel_size: int = 5,
    ) -> None:
        super().__init__()
        self.convlstm = ConvLSTM2D(1, filters, kernel_size)
        self.head = _keras_linear(nn.Linear(filters * height * width, n_classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (batch, time, height, width), values 0..1
        return self.head(self.convlstm(x.unsqueeze(2)).flatten(1))


def _keras_lstm(lstm: nn.LSTM) -> nn.LSTM:
    """Keras LSTM initialisation on a torch LSTM: glorot input weights, orthogonal recurrent
    weights, forget-gate bias 1. torch has two bias vectors per layer; one carries Keras' bias."""
    for name, p in lstm.named_parameters():
        if name.startswith("weight_ih"):
            for chunk in p.data.chunk(4, 0):
                nn.init.xavier_uniform_(chunk)
        elif name.startswith("weight_hh"):
            for chunk in p.data.chunk(4, 0):
                nn.init.orthogonal_(chunk)
        elif name.startswith("bias_ih"):
            p.data.zero_()
            n = p.shape[0] // 4
            p.data[n : 2 * n] = 1.0  # torch gate order i, f, g, o
        elif name.startswith("bias_hh"):
            p.data.zero_()
    return lstm


class KinestheticLSTM(nn.Module):
    """The paper's kinesthetic network: LSTM 1000 -> LSTM 100 -> linear N.

    The original feeds the (4, 41) array as 4 time steps of 41 features, so the joints are the
    sequence; this keeps that layout (the caller passes (batch, 4, 41))."""

    def __init__(
        self, n_classes: int, n_features: int = 41, hidden1: int = 1000, hidden2: int = 100
    ) -> None:
        super().__init__()
        self.lstm1 = _keras_lstm(nn.LSTM(n_features, hidden1, batch_first=True))
        self.lstm2 = _keras_lstm(nn.LSTM(hidden1, hidden2, batch_first=True))
        self.head = _keras_linear(nn.Linear(hidden2, n_classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, _ = self.lstm1(x)
        _, (last, _) = self.lstm2(h)
        return self.head(last[-1])


class FusionMLP(nn.Module):
    """The paper's fusion network on the two posteriors: 2N -> 64 -> 64 -> N, ReLU."""

    def __init__(self, n_classes: int, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(
            _keras_linear(nn.Linear(2 * n_classes, hidden)),
            nn.ReLU(),
            _keras_linear(nn.Linear(hidden, hidden)),
            nn.ReLU(),
            _keras_linear(nn.Linear(hidden, n_classes)),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class TactileCNN(nn.Module):
    """Two conv blocks on (channels, 14, 25) summary images (temporal max and mean, pooled 2x).

    The object identity is in the contact pattern far more than in its timing (a linear model on
    the flattened frames already reaches ~99 %), so summarising the 21 frames costs little
    accuracy and saves ~20x compute against a recurrence over them.

    ``members`` > 1 makes it an ensemble of that many independent networks in one module
    (grouped convolutions: no weight is shared), trained on the same batches; the output is
    then (batch, members, classes) logits. (Measured on the 2-core VM: the cost grows linearly
    with the members, so this saves no time against separate networks; it is kept for the
    single-module bundle layout.)"""

    def __init__(
        self,
        n_classes: int,
        in_channels: int = 2,
        height: int = 14,
        width: int = 25,
        width_mult: int = 24,
        dropout: float = 0.2,
        members: int = 1,
    ) -> None:
        super().__init__()
        w, e = width_mult, members
        self.members = e
        self.features = nn.Sequential(
            nn.Conv2d(in_channels * e, w * e, 3, padding=1, groups=e),
            nn.BatchNorm2d(w * e),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(w * e, 2 * w * e, 3, padding=1, groups=e),
            nn.BatchNorm2d(2 * w * e),
            nn.ReLU(),
            nn.MaxPool2d(2),
        )
        self.flat = 2 * w * (height // 4) * (width // 4)
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Conv1d(self.flat * e, n_classes * e, 1, groups=e)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        h = self.features(x.repeat(1, self.members, 1, 1) if self.members > 1 else x)
        # (b, e*c, h, w) -> per member flatten -> (b, e*flat, 1)
        h = h.reshape(b, self.members, -1).reshape(b, -1, 1)
        out = self.head(self.dropout(h)).reshape(b, self.members, -1)
        return out[:, 0] if self.members == 1 else out


class KinestheticConv1D(nn.Module):
    """A 1-D CNN over time: (channels, 41) -> 3 conv layers -> mean and max over time -> N.

    ``members``: an ensemble in one module, as in :class:`TactileCNN`."""

    def __init__(
        self,
        n_classes: int,
        in_channels: int = 8,
        width: int = 64,
        dropout: float = 0.3,
        members: int = 1,
    ) -> None:
        super().__init__()
        w, e = width, members
        self.members = e
        self.features = nn.Sequential(
            nn.Conv1d(in_channels * e, w * e, 5, padding=2, groups=e),
            nn.BatchNorm1d(w * e),
            nn.ReLU(),
            nn.Conv1d(w * e, w * e, 5, padding=2, groups=e),
            nn.BatchNorm1d(w * e),
            nn.ReLU(),
            nn.MaxPool1d(2),
            nn.Conv1d(w * e, w * e, 3, padding=1, groups=e),
            nn.BatchNorm1d(w * e),
            nn.ReLU(),
        )
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Conv1d(2 * w * e, n_classes * e, 1, groups=e)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        h = self.features(x.repeat(1, self.members, 1) if self.members > 1 else x)
        h = h.reshape(b, self.members, -1, h.shape[-1])  # (b, e, w, t)
        z = torch.cat([h.mean(3), h.amax(3)], 2).reshape(b, -1, 1)  # per member: mean, max
        out = self.head(self.dropout(z)).reshape(b, self.members, -1)
        return out[:, 0] if self.members == 1 else out


class TactileMLP(nn.Module):
    """A small MLP over a feature vector (``tactile_profiles``): few weights, for data with
    few distinct tactile arrays per object."""

    def __init__(
        self, n_classes: int, in_features: int = 117, hidden: int = 64, dropout: float = 0.3
    ) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_features, hidden),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, n_classes),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class TactileNearest(nn.Module):
    """Soft nearest neighbours over a feature vector: the training grasps' features are kept
    (buffers), a grasp's class score is the log mean of exp(-distance^2 / tau) over that
    class's grasps; only tau is learned. In training a grasp never matches its own array or a
    bit-identical copy (distance 0), so tau is fitted on how far *other* arrays of an object
    lie, which is what a new grasp asks (1-2 distinct arrays per object on the published data). With
    ``floor`` > 0 the class probabilities are mixed with the uniform distribution; with
    ``pool="max"`` a class scores by its nearest grasp instead of the mean over its grasps,
    so an object placed several ways is not penalised for the placements a grasp is not."""

    def __init__(
        self, n_classes: int, in_features: int = 117, floor: float = 0.0, pool: str = "mean"
    ) -> None:
        super().__init__()
        if not 0.0 <= floor < 1.0:
            raise TypeError(f"floor must be in [0, 1), got {floor}")
        if pool not in ("mean", "max"):
            raise TypeError(f"pool must be 'mean' or 'max', got {pool!r}")
        self.n_classes = n_classes
        self.floor = float(floor)
        self.pool = pool
        self.register_buffer("memory", torch.zeros(0, in_features))
        self.register_buffer("memory_y", torch.zeros(0, dtype=torch.long))
        self.log_tau = nn.Parameter(torch.tensor([math.log(float(in_features))]))

    def memorise(self, x: torch.Tensor, y: torch.Tensor) -> None:
        self.memory = x.detach().clone().float()
        self.memory_y = y.detach().clone().long()

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        # the memory's size is the training set's, not known when the network is built; so
        # its shape is checked here, where torch checks every other tensor's
        memory, memory_y = state_dict["memory"], state_dict["memory_y"]
        features = self.memory.shape[1]
        if memory.dim() != 2 or memory.shape[1] != features or not len(memory):
            raise RuntimeError(
                f"memory has shape {tuple(memory.shape)}, expected (n, {features}) with n >= 1"
            )
        if memory_y.shape != (len(memory),):
            raise RuntimeError(
                f"memory_y has shape {tuple(memory_y.shape)}, expected ({len(memory)},)"
            )
        if (
            memory_y.dtype.is_floating_point
            or not ((memory_y >= 0) & (memory_y < self.n_classes)).all()
        ):
            raise RuntimeError(f"memory_y holds labels outside 0..{self.n_classes - 1}")
        self.memory = memory.clone().float()
        self.memory_y = memory_y.clone().long()
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = torch.cdist(x.float(), self.memory).pow(2)
        s = -d / self.log_tau.exp()
        if self.training:  # filled, not made infinite: an infinite distance's gradient is NaN
            s = s.masked_fill(d.detach() < 1e-6, -1e4)
        onehot = F.one_hot(self.memory_y, self.n_classes).T.bool()  # (classes, memory)
        counts = onehot.sum(1).clamp_min(1).log()
        if self.pool == "max":  # the class's nearest grasp: one placement of many decides
            out = torch.stack(
                [s.masked_fill(~onehot[c], -1e4).amax(1) for c in range(self.n_classes)], 1
            )
        else:
            out = torch.stack(
                [
                    torch.logsumexp(s.masked_fill(~onehot[c], -1e4), 1) - counts[c]
                    for c in range(self.n_classes)
                ],
                1,
            )
        out = out.clamp_min(-1e4)
        if self.floor:
            # mixed with the uniform distribution: a new array that lies nearest another
            # object's keeps some probability for the rest, so one overconfident miss cannot
            # veto the kinesthetic evidence in a Bayesian product
            mixed = (1 - self.floor) * out.softmax(1) + self.floor / self.n_classes
            out = mixed.log()
        return out


#: architecture name -> network class; the names are stored in model bundles
ARCHITECTURES: dict[str, type[nn.Module]] = {
    "tactile_convlstm": TactileConvLSTM,
    "kinesthetic_lstm": KinestheticLSTM,
    "fusion_mlp": FusionMLP,
    "tactile_cnn": TactileCNN,
    "kinesthetic_conv1d": KinestheticConv1D,
    "tactile_mlp": TactileMLP,
    "tactile_nearest": TactileNearest,
}


def build(arch: str, n_classes: int, **hparams) -> nn.Module:
    from ..errors import ModelError

    try:
        cls = ARCHITECTURES[arch]
    except KeyError:
        raise ModelError(
            f"unknown network architecture {arch!r}",
            hint=f"known: {', '.join(sorted(ARCHITECTURES))}",
        ) from None
    try:
        return cls(n_classes, **hparams)
    except TypeError as exc:
        raise ModelError(f"bad hyperparameters for {arch}: {exc}") from None
