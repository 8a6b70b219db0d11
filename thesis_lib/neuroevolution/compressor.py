"""The compressor objective of Section 7.2, evaluated for a whole population at once.

The CNN compressor (Table 7.1, :class:`~thesis_lib.networks.CNNCompressor`) maps
each of the 40 training images D_i to a feature vector phi_i in R^3. Its
parameters are evolved (Algorithm 1) to *discriminate* between the images:

    J(theta) = mean_{i<j} ||phi_i - phi_j|| + min_{i<j} ||phi_i - phi_j||

over the distinct image pairs, where each phi_i has first been L2-normalised.

Two details the printed formula leaves open, decided here:

* **Normalisation.** The 2016 code divided every feature vector by its L2 norm
  (the 2016 code; README). After the final ReLU a vector can be all zero; we define
  the normalised zero vector as the zero vector, so two all-zero images are at
  distance 0 and an all-zero and a unit vector at distance 1. The fitness of a
  network whose features are all zero is therefore exactly 0, never NaN.
  Features are non-negative, so every distance is at most sqrt(2) and
  J <= 2 sqrt(2); the thesis's best is 1.30.
* **The 1/|D| factor.** The formula prints ``1/|D| * sum``; with 40 images and
  780 pairs that would not be an average. The 2016 code took the mean of
  ``pdist`` (the mean over the 780 pairs), which is what we do.

* **The ceiling.** Because the objective only sees non-negative unit vectors,
  no network can beat the best arrangement of free points in the positive
  octant; :func:`fitness_ceiling` estimates it numerically at about 1.0 for
  40 images, below the thesis's reported 1.30 (see notebook 01).

Image preprocessing (:func:`thesis_lib.networks.images_to_tensor`, beside the network) is ``x / 255`` to ``[0, 1]``:
the thesis does not state the compressor's input scaling, so this is our
choice; notebook 02 reuses the same function so the controller sees features of
images scaled exactly as in training.

Batched evaluation (EVALUATE-FITNESS-PARALLEL of Algorithm 1): the flat
parameter vectors of N individuals are stacked into the weights of one network
and the whole population runs on the 40 images at once; identical individuals,
and identical first-layer filters, are computed once (an evolved population is
full of them). How, and why it is fast, is :mod:`thesis_lib.neuroevolution.compressor_forward`,
the one home of the compressor's forward pass. The flat layout is that of
:mod:`thesis_lib.common.flat_params` (``model.parameters()`` order of :class:`CNNCompressor`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from thesis_lib.common.flat_params import vector_to_model
from thesis_lib.networks import CNNCompressor, images_to_tensor
from thesis_lib.neuroevolution.compressor_forward import (
    DEFAULT_CHUNK_ELEMENTS,
    population_features,  # the stacked forward of the whole population
)


def normalise_features(features: torch.Tensor) -> torch.Tensor:
    """L2-normalise the last axis; an all-zero vector stays zero (see module docstring)."""
    norms = features.norm(dim=-1, keepdim=True)
    return torch.where(norms > 0, features / norms.clamp_min(1e-30), torch.zeros_like(features))


def discrimination_fitness(features: torch.Tensor) -> torch.Tensor:
    """Section 7.2 objective for ``(N, n_images, d)`` raw features -> ``(N,)`` fitness.

    mean + min of the Euclidean distances between L2-normalised features over the
    ``n_images * (n_images - 1) / 2`` distinct pairs (``scipy.spatial.distance.pdist``
    order and meaning).
    """
    feats = torch.as_tensor(features)
    if feats.dim() == 2:
        feats = feats.unsqueeze(0)
    if feats.dim() != 3 or feats.shape[1] < 2:
        raise ValueError(f"need features of shape (N, n_images >= 2, d), got {tuple(feats.shape)}")
    unit = normalise_features(feats.double())
    rows, cols = torch.triu_indices(unit.shape[1], unit.shape[1], offset=1)
    distances = (unit[:, rows, :] - unit[:, cols, :]).norm(dim=-1)  # (N, pairs)
    return distances.mean(dim=1) + distances.min(dim=1).values


def compressor_fitness(
    population: np.ndarray | torch.Tensor,
    images: torch.Tensor,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
    final_relu: bool = True,
    score: Callable[[np.ndarray], float] | None = None,
) -> np.ndarray:
    """Fitness of every row of a ``(N, 993)`` population on ``images``: ``(N,)`` float64.

    The batched objective used by Algorithm 1 for the compressor; wrap it as
    ``BatchedEvaluator(CompressorObjective(images))`` or use
    :class:`CompressorObjective` directly. ``score`` replaces the Section 7.2 objective:
    it is called once per individual with that network's raw ``(n_images, 3)`` features
    (float64, not normalised) and returns its fitness.
    """
    features = population_features(population, images, chunk_elements, final_relu)
    if score is None:
        return discrimination_fitness(features).numpy()
    return np.array([float(score(f)) for f in features.double().numpy()], dtype=np.float64)


def single_features(vector: Sequence[float] | np.ndarray, images: torch.Tensor) -> torch.Tensor:
    """Features ``(n_images, 3)`` of ONE individual through the plain :class:`CNNCompressor`.

    The per-individual reference path: used by the test that checks the batched
    network and by the benchmark's baseline.
    """
    model = vector_to_model(np.asarray(vector, dtype=np.float32), CNNCompressor())
    with torch.no_grad():
        return model(torch.as_tensor(images, dtype=torch.float32))


class CompressorObjective:
    """Batched Section 7.2 objective bound to a fixed image set: ``(N, 993) -> (N,)``.

    Picklable (it holds only the image tensor), so it can also be sent to
    worker processes.

    ``final_relu=False`` is a hypothesis check, not the thesis's network: it
    drops ReLU 4, so the features may leave the positive octant. After ReLU the
    L2-normalised features are non-negative unit vectors, whose best arrangement
    scores about 1.0 (:func:`fitness_ceiling`), below the thesis's reported 1.30;
    without the last ReLU the same GA reaches about 1.4 (notebook 01).

    ``score`` swaps the Section 7.2 objective for another one (see
    :func:`compressor_fitness`); the default ``None`` is the thesis's.
    """

    def __init__(
        self,
        images: np.ndarray | torch.Tensor,
        chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
        final_relu: bool = True,
        score: Callable[[np.ndarray], float] | None = None,
    ):
        tensor = torch.as_tensor(images)
        self.images = images_to_tensor(tensor) if tensor.dtype == torch.uint8 else tensor.float()
        if self.images.dim() != 4 or self.images.shape[0] < 2:
            raise ValueError(
                f"need at least 2 images shaped (n, 1, H, W) or (n, H, W); got {tuple(self.images.shape)}"
            )
        if score is not None and not callable(score):
            raise TypeError(f"score must be a function of the features, got {type(score).__name__}")
        self.chunk_elements = chunk_elements
        self.final_relu = final_relu
        self.score = score

    def __call__(self, population: np.ndarray) -> np.ndarray:
        return compressor_fitness(
            population, self.images, self.chunk_elements, self.final_relu, self.score
        )

    def features(self, vector: np.ndarray) -> np.ndarray:
        """L2-normalised features ``(n_images, 3)`` of one individual (Figure 7.3)."""
        raw = population_features(
            np.asarray(vector)[None, :], self.images, self.chunk_elements, self.final_relu
        )
        return normalise_features(raw[0]).numpy()

    def separation(self, vector: np.ndarray, close: float = 0.05) -> dict[str, float]:
        """How one individual spreads the images (the clusters of Figure 7.3): its Section 7.2
        fitness, the mean and the smallest distance between its normalised features, how many
        images it maps to the zero vector, and how many pairs lie closer than ``close``."""
        unit = self.features(vector)
        rows, cols = np.triu_indices(len(unit), k=1)
        distances = np.linalg.norm(unit[rows] - unit[cols], axis=1)
        return {
            "fitness": float(discrimination_fitness(torch.as_tensor(unit)[None])[0]),
            "mean distance": float(distances.mean()),
            "min distance": float(distances.min()),
            "images at zero": int((np.linalg.norm(unit, axis=1) == 0).sum()),
            f"pairs closer than {close:g}": int((distances < close).sum()),
        }


BEST_CNN_FILE = "best_cnn.pt"
"""File name (in a results directory) of the evolved compressor's ``state_dict``."""


def save_compressor(vector: np.ndarray, path: str | Path) -> Path:
    """Save an evolved flat vector as a ``CNNCompressor`` ``state_dict`` (``.pt``) and as ``.npy``.

    ``<path>`` gets the state dict (load it with :func:`load_compressor` or
    ``torch.load(path, weights_only=True)``); ``<path>.with_suffix('.npy')`` the
    flat 993-vector in :mod:`thesis_lib.common.flat_params` order.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = vector_to_model(np.asarray(vector, dtype=np.float32), CNNCompressor())
    torch.save(model.state_dict(), path)
    np.save(path.with_suffix(".npy"), np.asarray(vector, dtype=np.float32))
    return path


def load_compressor(path: str | Path) -> CNNCompressor:
    """Load an evolved compressor from a ``.pt`` state dict or a ``.npy`` flat vector."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no evolved compressor at {path}; run notebooks/01_cnn_compressor_evolution.ipynb "
            f"(it writes {BEST_CNN_FILE} into its results_dir)"
        )
    model = CNNCompressor()
    if path.suffix == ".npy":
        return vector_to_model(np.load(path, allow_pickle=False), model)
    model.load_state_dict(torch.load(path, weights_only=True))
    return model


def fitness_ceiling(
    n_images: int = 40, dims: int = 3, restarts: int = 3, steps: int = 2000, seed: int = 0
) -> float:
    """Estimate the best Section 7.2 fitness ANY compressor could reach on ``n_images`` images:
    the best of :func:`fitness_ceiling_restarts`."""
    return max(fitness_ceiling_restarts(n_images, dims, restarts, steps, seed))


def fitness_ceiling_restarts(
    n_images: int = 40, dims: int = 3, restarts: int = 3, steps: int = 2000, seed: int = 0
) -> list[float]:
    """The Section 7.2 fitness of the best arrangement each random restart finds.

    The objective only sees the normalised features, which after the last ReLU
    are non-negative unit vectors (or zero). So no network can beat the best
    arrangement of ``n_images`` free points in the positive orthant of the unit
    sphere. :func:`ceiling_arrangements` finds such arrangements numerically; this
    returns the exact objective of each. Each is a lower estimate of the true ceiling
    (a local optimum); their spread shows how far apart the local optima are. For 40
    points in three dimensions they are about 1.0.
    """
    arrangements = ceiling_arrangements(n_images, dims, restarts, steps, seed)
    return [arrangement_fitness(points) for points in arrangements]


def arrangement_fitness(points: np.ndarray) -> float:
    """The Section 7.2 fitness of one ``(n_images, d)`` arrangement of feature points (as if
    a network had computed them): :func:`discrimination_fitness` of a population of one."""
    return float(discrimination_fitness(torch.as_tensor(points)[None])[0])


def ceiling_arrangements(
    n_images: int = 40, dims: int = 3, restarts: int = 3, steps: int = 2000, seed: int = 0
) -> list[np.ndarray]:
    """The ``(n_images, dims)`` non-negative points each restart of the ceiling search ends
    at (Section 7.2's objective normalises them; :func:`fitness_ceiling_restarts` scores
    them): Adam on free points with a soft minimum, from ``restarts`` uniform random
    starts drawn from one ``torch.Generator`` seeded with ``seed``. No network is involved."""
    generator = torch.Generator().manual_seed(seed)
    rows, cols = torch.triu_indices(n_images, n_images, offset=1)
    found = []
    for _ in range(restarts):
        points = torch.rand(n_images, dims, generator=generator).requires_grad_(True)
        optimiser = torch.optim.Adam([points], lr=0.01)
        for _ in range(steps):
            unit = F.relu(points) + 1e-6
            unit = unit / unit.norm(dim=1, keepdim=True)
            distances = (unit[rows] - unit[cols] + 1e-12).norm(dim=1)
            soft_min = -0.02 * torch.logsumexp(-distances / 0.02, dim=0)
            loss = -(distances.mean() + soft_min)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        found.append(F.relu(points).detach().numpy().copy())
    return found
