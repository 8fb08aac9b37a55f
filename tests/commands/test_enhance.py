"""`mhad_ext enhance` and `mhad_ext train-brace`: any registered method on any dataset (with or
without a reference), written as a dataset of its own through the engine."""
from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import dask_tasks_done, noisy_dataset  # noqa: E402

from mhad_ext.cli import main
from mhad_ext.core.skeletons import MHAD16
from mhad_ext.methods import kalman, torch_import_error
from mhad_ext.shards.dataset import open_dataset


def test_enhance_a_dataset_without_reference_resumes_and_records_provenance(tmp_path, capsys):
    src = noisy_dataset(tmp_path / "v", n=2, frames=120, reference=False,
                        gaps=((MHAD16.index("LWrist"), 30, 70),))     # 1.3 s: no output there
    out = tmp_path / "out"
    assert main(["enhance", str(src), "--method", "tkf", "--out", str(out), "--no-progress"]) == 0
    vdir = out / "mhad_test_tkf" / "1.0.0"
    ds = open_dataset(vdir)
    assert len(ds) == 2 and ds.stage == "enhance"
    seq = ds["S01_A01_R01"]
    given = open_dataset(src)["S01_A01_R01"]
    expect = kalman.tkf(given.positions.astype(np.float64), mask=given.mask, fps=30.0,
                        adaptive=kalman.AdaptiveLimits(), max_gap_s=kalman.DEFAULT_MAX_GAP_S)
    lw = MHAD16.index("LWrist")
    assert not seq.mask[30:70, lw].any() and np.isnan(seq.positions[30:70, lw]).all()
    np.testing.assert_allclose(seq.positions[seq.mask], expect[seq.mask], atol=1e-3)  # float32
    np.testing.assert_array_equal(seq.arrays["input"], given.positions)
    prov = seq.attrs["enhanced"]
    assert prov["method"] == "tkf" and prov["params"]["max_gap_s"] == 0.5
    assert prov["params"]["tkf_c"] == kalman.AdaptiveLimits().c and prov["models_sha256"] == {}
    # resumable like a build: a second run computes nothing, a changed parameter recomputes
    capsys.readouterr()
    assert main(["enhance", str(src), "--method", "tkf", "--out", str(out), "--no-progress"]) == 0
    assert "enhance: done 0, skipped 2" in capsys.readouterr().out
    assert main(["enhance", str(src), "--method", "tkf", "--max-gap-s", "2", "--out", str(out),
                 "--no-progress"]) == 0
    assert "enhance: done 2" in capsys.readouterr().out
    assert open_dataset(vdir)["S01_A01_R01"].mask[30:70, lw].all()     # 1.3 s < 2 s: bridged
    assert main(["validate", str(vdir)]) == 0


def test_enhance_refuses_an_unknown_method_and_a_missing_model(tmp_path, capsys):
    src = noisy_dataset(tmp_path / "v", n=1, frames=60)
    assert main(["enhance", str(src), "--method", "bogus", "--out", str(tmp_path / "o")]) == 2
    assert "bogus" in capsys.readouterr().err
    assert main(["enhance", str(src), "--method", "brace", "--out", str(tmp_path / "o")]) == 2
    assert "needs a trained brace model" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_train_brace_refuses_a_dataset_without_reference(tmp_path, capsys):
    if torch_import_error() is not None:
        pytest.skip("needs PyTorch")
    src = noisy_dataset(tmp_path / "v", n=1, frames=60, reference=False)
    assert main(["train-brace", "--train", str(src), "--out", str(tmp_path / "b.pt")]) == 2
    err = capsys.readouterr().err
    assert "has no reference field" in err and "Fix:" in err and not (tmp_path / "b.pt").exists()


@pytest.mark.slow
def test_train_brace_then_enhance_scores_as_evaluates_brace_row(tmp_path, capsys):
    """The enhanced dataset keeps the reference: its positions score exactly as evaluate's
    brace row on the source (float32 storage aside)."""
    if torch_import_error() is not None:
        pytest.skip("needs PyTorch")
    cam = {"camera_centre_mm": [2000.0, 1300.0, 2500.0]}
    src = noisy_dataset(tmp_path / "v", n=2, frames=150, attrs=cam)
    model = tmp_path / "brace.pt"
    assert main(["train-brace", "--train", str(src), "--out", str(model), "--epochs", "2"]) == 0
    assert "train-brace: 2/2 epoch" in capsys.readouterr().err
    assert main(["enhance", str(src), "--method", "brace", "--brace-model", str(model),
                 "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    vdir = tmp_path / "out" / "mhad_test_brace" / "1.0.0"
    sha = open_dataset(vdir)["S01_A01_R01"].attrs["enhanced"]["models_sha256"]["brace"]
    assert len(sha) == 64
    assert main(["evaluate", str(src), "--methods", "brace", "--brace-model", str(model),
                 "--out", str(tmp_path / "e1")]) == 0
    assert main(["evaluate", str(vdir), "--methods", "raw", "--out", str(tmp_path / "e2")]) == 0
    a = json.loads((tmp_path / "e1" / "report.json").read_text())["methods"]["brace"]
    b = json.loads((tmp_path / "e2" / "report.json").read_text())["methods"]["raw"]
    assert b["mpjpe_mm"] == pytest.approx(a["mpjpe_mm"], abs=1e-4)
    assert b["coverage"] == pytest.approx(a["coverage"])


@pytest.mark.slow
def test_enhance_on_a_dask_scheduler_writes_the_arrays_of_a_local_run(tmp_path, dask_scheduler):
    """`enhance --scheduler tcp://…` builds on a real cluster (a `dask scheduler` and two `dask
    worker` processes sharing this file system): the same shards as a run in this process,
    and every output the library's TKF of the input."""
    src = noisy_dataset(tmp_path / "v", n=3, frames=90, reference=False)
    before = dask_tasks_done(dask_scheduler).get("execute_task", 0)
    for name, where in (("local", []), ("dask", ["--scheduler", dask_scheduler])):
        assert main(["enhance", str(src), "--method", "tkf", "--out", str(tmp_path / name),
                     "--no-progress", *where]) == 0
    assert dask_tasks_done(dask_scheduler).get("execute_task", 0) - before == 3   # one per sequence
    local, dask = (open_dataset(tmp_path / n / "mhad_test_tkf" / "1.0.0") for n in ("local", "dask"))
    assert sorted(dask.ids) == sorted(local.ids) == sorted(open_dataset(src).ids)
    for seq_id in local.ids:
        a, b = local[seq_id], dask[seq_id]
        np.testing.assert_array_equal(b.positions, a.positions)
        np.testing.assert_array_equal(b.mask, a.mask)
        given = open_dataset(src)[seq_id]
        expect = kalman.tkf(given.positions.astype(np.float64), mask=given.mask, fps=30.0,
                            adaptive=kalman.AdaptiveLimits(), max_gap_s=kalman.DEFAULT_MAX_GAP_S)
        np.testing.assert_allclose(b.positions[b.mask], expect[b.mask], atol=1e-3)  # float32
