"""Distributed training through torchrun: 2 CPU processes on the gloo backend."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from inference.checkpoint import load_model


@pytest.mark.slow
def test_torchrun_two_cpu_processes(tmp_path, npz_data):
    out = tmp_path / "ddp.pt"
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "inference.train", "--data", str(npz_data),
           "--out", str(out), "--epochs", "1", "--graph-dim", "8", "--lstm-dim", "16", "--mlp-dim", "32",
           "--horizon", "2", "--no-progress", "--threads", "1", "--device", "cpu"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env,
                          cwd=Path(__file__).resolve().parents[2])
    assert proc.returncode == 0, proc.stderr[-3000:]
    model, ck = load_model(out)
    assert ck["train"]["world_size"] == 2
    assert model(torch.rand(1, 4, 25, 4))[0].shape == (1, 2, 25)
