"""Inference tests: few threads (the CI machine is small and shared), tiny synthetic data sets."""

import pytest
import torch

from tests.inference.synth import synthetic_episodes

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def episodes():
    """12 synthetic grasp episodes (150 samples each)."""
    return synthetic_episodes(12, seed=3)


@pytest.fixture(scope="session")
def npz_data(tmp_path_factory, episodes):
    from inference.dataset import save_npz

    path = tmp_path_factory.mktemp("data") / "demos.npz"
    return save_npz(episodes, path)
