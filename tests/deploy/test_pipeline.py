"""Glove -> inference -> hand-controller as separate processes over Zenoh: commands come out."""

from deploy.bench_pipeline import _checkpoint, bench_pipeline
from deploy.procs import free_port, spawn_glh, stop_all


def test_glove_infer_hand_pipeline_produces_commands(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn_glh("router", "--listen", endpoint, "--no-multicast")
    try:
        result = bench_pipeline(endpoint, _checkpoint(tmp_path / "tk-stgn.pt"), samples=60, rate_hz=30.0)
    finally:
        stop_all((router,))
    cmd, tgt = result["command"], result["target"]
    assert cmd["n"] >= 30 and tgt["n"] >= 30, result  # most samples made it through both hops
    assert 0 < tgt["p50_ms"] <= cmd["p50_ms"] < 1000  # a command comes after its target, from the same sample
