import random

import numpy as np
import pytest
import torch

from thesis_lib.common.seeding import seed_everything


def draw():
    return random.random(), np.random.rand(), torch.rand(1).item()


def test_same_seed_same_draws_and_a_device():
    device = seed_everything(7)
    first = draw()
    assert isinstance(device, torch.device)
    assert device.type == ("cuda" if torch.cuda.is_available() else "cpu")
    seed_everything(7)
    assert draw() == first
    seed_everything(8)
    assert draw() != first


@pytest.mark.parametrize("bad", [-1, 2**32, 1.5, "3", True])
def test_bad_seed_is_a_clear_error(bad):
    with pytest.raises((TypeError, ValueError), match="seed"):
        seed_everything(bad)
