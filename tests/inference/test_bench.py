import json

from inference import bench


def test_bench_small_run(tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = bench.main(["--iters", "30", "--budget", "0.3", "--batches", "1,4", "--threads", "1", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    for m in ("tk-stgn", "act"):
        assert res[f"{m}.batch1.p50_ms"] > 0 and res[f"{m}.batch1.p99_ms"] >= res[f"{m}.batch1.p50_ms"]
        assert res[f"{m}.best.windows_per_s"] > 0
    text = capsys.readouterr().out
    assert "tk-stgn" in text and "act" in text and "p50 ms" in text


def test_bench_help(capsys):
    import pytest

    with pytest.raises(SystemExit):
        bench.main(["--help"])
    text = capsys.readouterr().out
    assert "example" in text and "glh bench inference" in text
