"""The speed benchmark writes valid rows (no timing assertions: speed claims come from runs)."""

from __future__ import annotations

import json

import pytest

from fvitgrasp.benchmark.run import ROW_KEYS, BenchmarkSpec, format_table, run_benchmark
from fvitgrasp.cli.main import main
from fvitgrasp.models import create_model


def test_quick_cli_writes_documented_rows(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["benchmark", "--quick", "--dtypes", "fp32,bf16,fp16", "--batch-sizes", "1,2",
                 "--out", str(out), "--no-progress"])
    assert code == 0
    rows = json.loads(out.read_text())
    n_params = sum(p.numel() for p in create_model("fvit_grasp_tiny").parameters())
    # tiny x {eager, fast} x {fp32, bf16} x {1, 2}; fp16 is CUDA-only and listed as skipped
    assert len(rows) == 8
    assert {(r["backend"], r["dtype"], r["batch"]) for r in rows} == {
        (b, d, n) for b in ("eager", "fast") for d in ("fp32", "bf16") for n in (1, 2)
    }
    for r in rows:
        assert set(ROW_KEYS) <= set(r)
        assert r["model"] == "fvit_grasp_tiny" and r["device"] == "cpu"
        assert r["latency_ms_p90"] >= r["latency_ms_median"] > 0
        assert r["fps"] == pytest.approx(r["batch"] / (r["latency_ms_median"] / 1e3), rel=1e-2)
        assert r["params_m"] == pytest.approx(n_params / 1e6, abs=1e-3) and r["gflops"] > 0
        if r["dtype"] == "fp32":
            assert r["within_tolerance"] is True and r["max_abs_diff"] <= 1e-4
        else:
            assert r["within_tolerance"] is None and 0 < r["max_abs_diff"] < 0.1
            assert 0.0 <= r["metric_agreement"] <= 1.0
    printed = capsys.readouterr().out
    assert "fvit_grasp_tiny" in printed and "skipped: fvit_grasp_tiny eager fp16" in printed


def test_table_ratios_against_baseline():
    rows = [
        {"model": m, "backend": "eager", "device": "cpu", "dtype": "fp32", "batch": 1, "params_m": 1.0,
         "gflops": 1.0, "latency_ms_median": ms, "latency_ms_p90": ms, "fps": 1e3 / ms, "max_abs_diff": 0.0,
         "within_tolerance": True}
        for m, ms in (("resnet50", 60.0), ("fvit_grasp_s", 30.0))
    ]
    table = format_table(rows)
    assert "vs resnet50 eager fp32 60.0 ms: x2.00" in table


def test_bad_spec_is_refused():
    with pytest.raises(ValueError, match="unknown backend"):
        run_benchmark(BenchmarkSpec(models=["fvit_grasp_tiny"], backends=["tensorrt"]))
    with pytest.raises(ValueError, match="multiples of 32"):
        run_benchmark(BenchmarkSpec(models=["fvit_grasp_tiny"], img_size=(60, 64)))
    with pytest.raises(ValueError, match="unknown model 'vgg'"):
        run_benchmark(BenchmarkSpec(models=["vgg"], backends=["eager"], img_size=(64, 64)), show_progress=False)
    assert main(["benchmark", "--quick", "--backends", "warp", "--no-progress"]) == 1


def test_onnxruntime_threads_do_not_spin_between_runs():
    """Spinning ONNX Runtime threads took the cores from the torch rows interleaved with
    them (compile bf16 27 instead of 9 ms per image on 2 cores): the session turns it off."""
    import onnxruntime  # noqa: F401  (a dependency: missing, the test fails)
    import torch

    from fvitgrasp.benchmark.backends import prepare_backend
    from fvitgrasp.models.registry import create_model

    model = create_model("fvit_grasp_tiny", img_size=(64, 64)).eval()
    prepared = prepare_backend(model, "onnxruntime", "fp32", torch.device("cpu"), torch.zeros(1, 3, 64, 64))
    options = prepared.fn.session.get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
