"""The three networks of the thesis, in torch.

* :class:`CNNCompressor` -- the evolved image compressor of Section 7.2, Table 7.1
  and Figure 7.1 (993 parameters, 64x64 grayscale in, 3 features out).
* :class:`ElmanController` -- the recurrent controller of Section 7.3
  (3 inputs, 3 tanh hidden units with recurrence, 3 linear outputs, 33 parameters).
  One instance can hold a whole population of independent controllers.
* :class:`QNetwork` -- the RC-NFQ action-value network of Section 8.2,
  Tables 8.1 and 8.2 (305,713 parameters).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
from torch import nn

from environment.robot.robot import N_ACTIONS
from thesis_lib.conv_gemm import conv1_patches, conv_trunk
from thesis_lib.dropout import FastDropout, dyadic_bits

IMAGE_SHAPE = (1, 64, 64)
"""Every network in the thesis reads one 64x64 grayscale image (channels first)."""

"""Robot actions of Section 6.8: forward, backward, left, right."""


class CNNCompressor(nn.Module):
    """Image compressor of Section 7.2 (Table 7.1, Figure 7.1).

    Four blocks of 2x2 convolution (stride 1), ReLU and max pooling with pool
    sizes 3, 2, 3, 2 (pool stride equal to the pool size, as in Keras). A
    ``(N, 1, 64, 64)`` batch gives ``(N, 3)`` non-negative features. It is
    trained by neuroevolution only, so it never needs gradients.
    """

    def __init__(self) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(1, 10, kernel_size=2),
            nn.ReLU(),
            nn.MaxPool2d(3),
            nn.Conv2d(10, 10, kernel_size=2),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(10, 10, kernel_size=2),
            nn.ReLU(),
            nn.MaxPool2d(3),
            nn.Conv2d(10, 3, kernel_size=2),
            nn.ReLU(),
            nn.MaxPool2d(2),
        )
        self.requires_grad_(False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Map ``(N, 1, 64, 64)`` float images to ``(N, 3)`` features."""
        return self.layers(images).flatten(1)

    @staticmethod
    def example_input() -> torch.Tensor:
        return torch.zeros(1, *IMAGE_SHAPE)


def images_to_tensor(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 grayscale images ``(N, 64, 64)`` or ``(N, 1, 64, 64)`` -> float32 ``(N, 1, 64, 64)`` in [0, 1].

    The compressor's input scaling (``x / 255``), shared by notebooks 01 and 02.
    Raises ``TypeError`` for non-uint8 input and ``ValueError`` for a wrong shape.
    """
    array = torch.as_tensor(np.asarray(images))
    if array.dtype != torch.uint8:
        raise TypeError(
            f"images_to_tensor expects uint8 grayscale images (0..255), got dtype {array.dtype}; "
            "convert with np.asarray(images, dtype=np.uint8) if they hold integer gray levels"
        )
    if array.dim() == 3:
        array = array.unsqueeze(1)
    if array.dim() != 4 or array.shape[1] != 1:
        raise ValueError(
            f"expected images of shape (N, H, W) or (N, 1, H, W), got {tuple(array.shape)}"
        )
    return array.float() / 255.0


class ElmanController(nn.Module):
    """Elman recurrent controller of Section 7.3, for one or many candidates.

    For controller ``k`` with input ``x`` (the 3 CNN features)::

        h_t = tanh(W_in[k] x_t + W_rec[k] h_{t-1} + b_h[k])
        o_t = W_out[k] h_t + b_out[k]

    That is Keras ``SimpleRNN(3)`` followed by ``Dense(3)``: 9 + 9 + 3 + 9 + 3 =
    33 parameters per controller. With ``n_controllers=B`` the module holds B
    independent controllers (a GA population) and steps them all in one batched
    call: ``forward`` takes ``(B, 3)`` and returns ``(B, 3)``.

    The flat parameter order of one controller is W_in (row-major, [hidden,
    input]), W_rec, b_h, W_out ([output, hidden]), b_out.
    The hidden state persists between calls until :meth:`reset`, which the race
    evaluation calls at the start of every race (as the 2016 code did).

    A controller's outputs do not depend on the others held beside it: ``bmm``
    multiplies each controller's own 3 x 3 matrices, and ``tanh`` is element-wise
    (``tests/test_row_invariance.py`` races cars alone and in batches, at several CPU
    dispatch levels).
    """

    n_inputs = 3
    n_hidden = 3
    n_outputs = 3

    def __init__(self, n_controllers: int = 1) -> None:
        super().__init__()
        if n_controllers < 1:
            raise ValueError(f"n_controllers must be at least 1, got {n_controllers}")
        b, i, h, o = n_controllers, self.n_inputs, self.n_hidden, self.n_outputs
        self.w_in = nn.Parameter(torch.empty(b, h, i))
        self.w_rec = nn.Parameter(torch.empty(b, h, h))
        self.b_h = nn.Parameter(torch.zeros(b, h))
        self.w_out = nn.Parameter(torch.empty(b, o, h))
        self.b_out = nn.Parameter(torch.zeros(b, o))
        for weight in (self.w_in, self.w_rec, self.w_out):
            nn.init.uniform_(weight, -1.0, 1.0)
        self.requires_grad_(False)
        self.register_buffer("hidden", torch.zeros(b, h), persistent=False)

    @property
    def n_controllers(self) -> int:
        return self.w_in.shape[0]

    @classmethod
    def parameters_per_controller(cls) -> int:
        i, h, o = cls.n_inputs, cls.n_hidden, cls.n_outputs
        return h * i + h * h + h + o * h + o

    def reset(self) -> None:
        """Zero the hidden state of every controller (start of a race)."""
        self.hidden.zero_()

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Advance every controller by one control step.

        ``features`` is ``(B, 3)`` (or ``(3,)`` when there is one controller);
        the result has the same leading shape and holds the 3 linear outputs.
        """
        single = features.dim() == 1
        x = features.reshape(-1, self.n_inputs).to(self.w_in.dtype)
        if x.shape[0] != self.n_controllers:
            raise ValueError(
                f"ElmanController holds {self.n_controllers} controllers but got "
                f"features for {x.shape[0]}"
            )
        pre = torch.bmm(self.w_in, x.unsqueeze(2)).squeeze(2)
        pre = pre + torch.bmm(self.w_rec, self.hidden.unsqueeze(2)).squeeze(2) + self.b_h
        self.hidden = torch.tanh(pre)
        out = torch.bmm(self.w_out, self.hidden.unsqueeze(2)).squeeze(2) + self.b_out
        return out[0] if single else out

    def load_population(self, vectors: torch.Tensor) -> None:
        """Load a ``(B, 33)`` matrix, one flat parameter vector per controller."""
        vectors = torch.as_tensor(vectors, dtype=self.w_in.dtype)
        expected = (self.n_controllers, self.parameters_per_controller())
        if tuple(vectors.shape) != expected:
            raise ValueError(
                f"expected a population matrix of shape {expected} "
                f"(controllers, parameters per controller), got {tuple(vectors.shape)}"
            )
        offset = 0
        for param in (self.w_in, self.w_rec, self.b_h, self.w_out, self.b_out):
            size = param[0].numel()
            param.data.copy_(vectors[:, offset : offset + size].reshape(param.shape))
            offset += size

    def _ordered(self) -> tuple[nn.Parameter, ...]:
        return (self.w_in, self.w_rec, self.b_h, self.w_out, self.b_out)


class QNetwork(nn.Module):
    """Action-value network Q(s, a) of Section 8.2 (Tables 8.1 and 8.2).

    The conv trunk (Table 8.1) maps a ``(N, 1, 64, 64)`` image to 1152 features:
    conv 16@8x8 stride 4, ReLU, dropout, conv 32@4x4 stride 2, ReLU, dropout,
    flatten. The head (Table 8.2) concatenates the one-hot action (4) and applies
    Dense 256, ReLU, dropout, Dense 1. Total: 305,713 parameters.

    Args:
        dropout: the dropout probability α_drop (Table 4.2); ``0.25`` in the
            thesis. ``0`` or ``None`` turns dropout off (Figure 8.7).
        wiring: ``"thesis"`` follows Table 8.2 (ReLU after Dense 256).
            ``"published"`` reproduces the 2016 code, where the dropout after
            Dense 256 took the Dense output directly, so the hidden layer was
            linear (see the README's facts from the 2016 code).

    Because the trunk does not depend on the action, :meth:`q_all` computes the
    trunk and the state part of Dense 256 once per state and adds each action's
    column of the Dense weights, giving Q(s, a) for all 4 actions at the cost of
    roughly one forward pass.

    The trunk runs as explicit GEMMs (:mod:`thesis_lib.conv_gemm`, the same sums
    in another order, and the same dropout masks); ``self.trunk`` holds its
    layers and is the layer-by-layer reference, used under bfloat16 autocast and
    for a dropout probability that is not a multiple of 1/256. A fit passes conv
    1's patches (:meth:`from_patches`), built once per fit.
    """

    trunk_features = 32 * 6 * 6
    hidden_units = 256

    def __init__(
        self,
        dropout: float | None = 0.25,
        wiring: Literal["thesis", "published"] = "thesis",
        n_actions: int = N_ACTIONS,
    ) -> None:
        super().__init__()
        if wiring not in ("thesis", "published"):
            raise ValueError(f"wiring must be 'thesis' or 'published', got {wiring!r}")
        p = float(dropout or 0.0)
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {dropout}")
        self.dropout_p = p
        self.wiring = wiring
        self.n_actions = n_actions
        self.trunk = nn.Sequential(
            nn.Conv2d(1, 16, kernel_size=8, stride=4),
            nn.ReLU(),
            FastDropout(p),
            nn.Conv2d(16, 32, kernel_size=4, stride=2),
            nn.ReLU(),
            FastDropout(p),
            nn.Flatten(),
        )
        self.dense1 = nn.Linear(self.trunk_features + n_actions, self.hidden_units)
        self.hidden_activation = nn.ReLU() if wiring == "thesis" else nn.Identity()
        self.hidden_dropout = FastDropout(p)
        self.dense2 = nn.Linear(self.hidden_units, 1)
        self._glorot_init()

    def _glorot_init(self) -> None:
        # Keras 0.x defaults, which the thesis used: Glorot-uniform weights with Keras's
        # fans (:func:`keras_fans`), zero biases.
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.Linear)):
                keras_glorot_uniform_(module.weight)
                nn.init.zeros_(module.bias)

    @staticmethod
    def example_input() -> torch.Tensor:
        return torch.zeros(1, *IMAGE_SHAPE)

    def _head(self, hidden_pre: torch.Tensor) -> torch.Tensor:
        hidden = self.hidden_dropout(self.hidden_activation(hidden_pre))
        return self.dense2(hidden).squeeze(-1)

    def uses_gemm_trunk(self) -> bool:
        """Whether :mod:`thesis_lib.conv_gemm` computes the trunk (else ``self.trunk``)."""
        return not torch.is_autocast_enabled("cpu") and (
            self.dropout_p == 0.0 or dyadic_bits(self.dropout_p) is not None
        )

    def features(self, states: torch.Tensor) -> torch.Tensor:
        """The trunk's 1152 features of frames ``(N, 1, 64, 64)``."""
        if not self.uses_gemm_trunk():
            return self.trunk(states)
        return self.features_from_patches(conv1_patches(states))

    def features_from_patches(self, patches: torch.Tensor) -> torch.Tensor:
        """The trunk's features from conv 1 patches ``(N, 225, 64)`` (:func:`conv1_patches`)."""
        conv1, conv2 = self.trunk[0], self.trunk[3]
        return conv_trunk(patches, conv1, conv2, self.dropout_p, self.training)

    def _q(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        if actions.dim() == 1:
            actions = nn.functional.one_hot(actions.long(), self.n_actions)
        merged = torch.cat([features, actions.to(features.dtype)], dim=1)
        return self._head(self.dense1(merged))

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q(s, a) for a batch: states ``(N, 1, 64, 64)``, actions ``(N,)`` ids or ``(N, 4)`` one-hot."""
        return self._q(self.features(states), actions)

    def from_patches(self, patches: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` from conv 1 patches ``(N, 225, 64)`` of the states."""
        return self._q(self.features_from_patches(patches), actions)

    def q_all(self, states: torch.Tensor) -> torch.Tensor:
        """Q(s, a) for every action, ``(N, n_actions)``, with the trunk computed once per state."""
        features = self.features(states)
        w_state = self.dense1.weight[:, : self.trunk_features]
        w_action = self.dense1.weight[:, self.trunk_features :]
        state_part = features @ w_state.T + self.dense1.bias  # (N, 256)
        hidden_pre = state_part.unsqueeze(1) + w_action.T.unsqueeze(0)  # (N, A, 256)
        return self._head(hidden_pre)

    def q_all_recomputed(self, states: torch.Tensor) -> torch.Tensor:
        """Q(s, a) for every action by running the whole network once per action.

        This is what the 2016 code did; it is kept for the benchmark and as a
        cross-check of :meth:`q_all`.
        """
        n = states.shape[0]
        columns = [
            self.forward(states, torch.full((n,), a, dtype=torch.long, device=states.device))
            for a in range(self.n_actions)
        ]
        return torch.stack(columns, dim=1)


def keras_fans(shape: tuple[int, ...]) -> tuple[int, int]:
    """(fan_in, fan_out) of a weight as Keras 0.x's ``get_fans`` counted them.

    A conv kernel ``(filters, channels, rows, cols)`` has fan_in = channels·rows·cols
    and fan_out = filters. torch's ``xavier_uniform_`` counts fan_out =
    filters·rows·cols instead, which makes the Table 8.1 kernels' limits 3.7x (conv 1)
    and 1.6x (conv 2) smaller than the thesis's. A dense weight (torch's ``(out, in)``)
    has fan_in = in and fan_out = out in both.
    """
    if len(shape) == 2:
        return shape[1], shape[0]
    if len(shape) == 4:
        return shape[1] * shape[2] * shape[3], shape[0]
    raise ValueError(f"keras_fans expects a dense (2-D) or conv (4-D) weight, got shape {shape}")


@torch.no_grad()
def keras_glorot_uniform_(weight: torch.Tensor) -> torch.Tensor:
    """Keras 0.x ``glorot_uniform``: U(-l, l) with l = sqrt(6 / (fan_in + fan_out)), in place."""
    fan_in, fan_out = keras_fans(tuple(weight.shape))
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    return weight.uniform_(-limit, limit)


def preprocess_frames(frames: torch.Tensor) -> torch.Tensor:
    """uint8 grayscale frames ``(N, 64, 64)`` or ``(N, 1, 64, 64)`` -> float in [-1, 1).

    This is the intended scaling of the thesis, ``(x - 128) / 128``, computed in
    floating point (the 2016 code wrapped around in uint8; see the README's facts from the 2016 code).
    """
    frames = torch.as_tensor(frames)
    if frames.dtype != torch.uint8:
        raise TypeError(f"expected uint8 frames, got {frames.dtype}")
    if frames.dim() == 3:
        frames = frames.unsqueeze(1)
    return (frames.float() - 128.0) / 128.0
