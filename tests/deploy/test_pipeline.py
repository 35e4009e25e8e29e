"""Glove -> inference -> hand-controller as separate processes over Zenoh: commands come out."""

from deploy.bench_pipeline import _checkpoint, _free_port, _glh, _stop, bench_pipeline


def test_glove_infer_hand_pipeline_produces_commands(tmp_path):
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = _glh("router", "--listen", endpoint, "--no-multicast")
    try:
        result = bench_pipeline(endpoint, _checkpoint(tmp_path / "tk-stgn.pt"), samples=60, rate_hz=30.0)
    finally:
        _stop(router)
    cmd, tgt = result["command"], result["target"]
    assert cmd["n"] >= 30 and tgt["n"] >= 30, result  # most samples made it through both hops
    assert 0 < tgt["p50_ms"] <= cmd["p50_ms"] < 1000  # a command comes after its target, from the same sample
