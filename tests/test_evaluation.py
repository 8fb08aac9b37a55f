"""The evaluate stage and command: methods, scores, report files, skipped methods."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mhad_ext.cli import main
from mhad_ext.dataset import open_dataset
from mhad_ext.errors import ShardError
from mhad_ext.evaluation import Scored, evaluate_dataset, render_report, score
from mhad_ext.sequence import Sequence
from mhad_ext.shards.manifest import Manifest
from mhad_ext.shards.store import write_shard
from mhad_ext.skeletons import MHAD16


def noisy_dataset(root, n=3, frames=300, sigma=40.0, seed=0, reference=True):
    """A version folder of smooth motion plus white noise, like an imported release."""
    rng = np.random.default_rng(seed)
    man = Manifest.new(root, dataset="mhad_test", dataset_version="1.0.0")
    man.data["pipeline"] = {"final_stage": "published"}
    t = np.arange(frames) / 30.0
    for i in range(n):
        base = rng.normal(0, 300, (1, 16, 3))
        ref = base + 200 * np.sin(2 * np.pi * 0.5 * t[:, None, None] + rng.uniform(0, 6, (1, 16, 3)))
        x = ref + rng.normal(0, sigma, ref.shape)
        arrays = {"time_s": t, "positions": x.astype(np.float32), "mask": np.ones((frames, 16), bool)}
        fields = ("positions",)
        if reference:
            arrays.update(reference=ref.astype(np.float32),
                          reference_mask=np.ones((frames, 16), bool))
            fields = ("positions", "reference")
        seq = Sequence(f"S0{i + 1}_A01_R01", arrays, MHAD16.joint_names, MHAD16.parents, 30.0,
                       "test", reference="reference" if reference else None,
                       position_fields=fields)
        write_shard(root / "published" / f"{seq.id}.h5", [seq], dataset="mhad_test",
                    dataset_version="1.0.0", stage="published")
        man.set_row("published", seq.id, {"status": "ok", "shard": f"published/{seq.id}.h5",
                                           "fingerprint": "x", "n_frames": frames})
    man.save()
    return root


def test_evaluate_command_writes_report_with_all_fields(tmp_path, capsys):
    ds = noisy_dataset(tmp_path / "v")
    assert main(["evaluate", str(ds), "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert "skipped ae: " in out and "kf-a" in out
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    for m in ("raw", "kf", "kf-rts", "tkf", "tkf-rts"):
        r = rep["methods"][m]
        for key in ("mpjpe_mm", "rmse_coord_mm", "bone_error_mm", "angle_error_deg",
                    "per_joint_mpjpe_mm"):
            assert key in r
        assert len(r["per_joint_mpjpe_mm"]) == 16
        assert rep["runtime"][m]["ms_per_frame"] > 0
    # white noise of 40 mm per axis: raw RMSE per coordinate ≈ 40, MPJPE ≈ 1.6 × 40
    assert rep["methods"]["raw"]["rmse_coord_mm"] == pytest.approx(40.0, rel=0.05)
    assert rep["methods"]["raw"]["mpjpe_mm"] == pytest.approx(40.0 * np.sqrt(8 / np.pi), rel=0.05)
    assert rep["methods"]["kf-rts"]["mpjpe_mm"] < 0.6 * rep["methods"]["raw"]["mpjpe_mm"]
    assert rep["methods"]["kf-rts"]["bone_error_mm"] < rep["methods"]["raw"]["bone_error_mm"]
    assert rep["condition"] == "mhad"
    md = (tmp_path / "rep" / "report.md").read_text()
    for table in ("Table 1", "Table 2", "Table 3", "Table 4", "Table 5", "Table 6"):
        assert table in md
    assert "| raw | " in md and "| 8.4 |" in md      # the paper's MHAD number beside ours
    for fig in ("per_joint_error.png", "trajectory.png", "skeletons.png"):
        assert (tmp_path / "rep" / "figures" / fig).read_bytes()[:4] == b"\x89PNG"


def test_metrics_only_use_samples_valid_in_both():
    rng = np.random.default_rng(3)
    ref = rng.normal(0, 100, (50, 16, 3))
    x = ref + 10.0
    out = ref + 10.0
    out[10:20] = ref[10:20] + 1000.0            # a wild stretch ...
    ref_mask = np.ones((50, 16), bool)
    ref_mask[10:20] = False                     # ... where the reference is missing
    item = Scored("S01_A01_R01", 30.0, x, np.ones((50, 16), bool), ref, ref_mask,
                  {"m": out}, {"m": 0.1})
    r = score([item], MHAD16)["m"]
    assert r["mpjpe_mm"] == pytest.approx(np.sqrt(300.0))
    assert r["coverage"] == pytest.approx(1.0)
    md = render_report({"m": r}, title="t", condition=None, skipped={"ae": "why"},
                       skeleton=MHAD16, n_sequences=1, n_frames=50)
    assert "| ae | skipped: why |" in md


def test_evaluate_needs_a_reference(tmp_path):
    ds = noisy_dataset(tmp_path / "v", n=1, reference=False)
    with pytest.raises(ShardError, match="no reference field"):
        evaluate_dataset(ds, out_dir=tmp_path / "rep")


def test_evaluate_stage_in_the_build(tmp_path, capsys):
    from mhad_ext.synth.tree import generate_tree

    raw = generate_tree(tmp_path / "raw", {"subjects": 1, "actions": 2, "seconds": 1.0,
                                           "seed": 9, "workers": 1}, log=lambda *a: None)
    assert main(["build", "--raw-root", str(raw), "--out", str(tmp_path / "out"),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "evaluate: done 2" in text and "skipped ae" in text
    vdir = next((tmp_path / "out" / "mhad_extended").iterdir())
    seq = open_dataset(vdir)["S01_A02_R01"]
    assert {"enh_raw", "enh_kf", "enh_tkf-rts"} <= set(seq.position_fields)
    np.testing.assert_array_equal(np.isnan(seq.arrays["enh_kf"]).any(-1), ~seq.arrays["enh_kf_mask"])
    rep = json.loads((vdir / "evaluation" / "report.json").read_text())
    assert rep["n_sequences"] == 2 and "tkf-rts" in rep["methods"]
    assert "ae" in rep["skipped"]


def test_a_method_that_ran_on_some_sequences_only_is_reported_not_scored():
    from mhad_ext.evaluation import drop_partial

    rng = np.random.default_rng(3)
    ref = rng.normal(0, 300, (40, 16, 3))
    ok = np.ones((40, 16), bool)

    def item(name, outputs):
        return Scored(name, 30.0, ref + 10, ok, ref, ok, outputs, {k: 0.01 for k in outputs})

    items = [item("S01_A01_R01", {"raw": ref + 10, "ae": ref + 5}),
             item("S01_A01_R02", {"raw": ref + 10})]
    with pytest.raises(ValueError, match="drop_partial"):
        score(items, MHAD16)
    skipped = {"ae": "cannot run on this data: too short"}
    drop_partial(items, skipped)
    assert skipped["ae"] == ("ran on 1 of 2 sequences, so it is not scored; on the others: "
                             "cannot run on this data: too short")
    assert all(set(i.outputs) == {"raw"} for i in items)
    assert score(items, MHAD16)["raw"]["mpjpe_mm"] == pytest.approx(np.sqrt(300.0))


def test_sequences_enhanced_by_different_models_are_not_scored_as_one_method():
    from mhad_ext.evaluation import drop_mixed_models

    ref = np.zeros((10, 16, 3))
    ok = np.ones((10, 16), bool)
    items = [Scored(f"S01_A01_R0{k}", 30.0, ref, ok, ref, ok,
                    {"raw": ref, "tkf": ref, "ae": ref, "tkf-a": ref}, {}) for k in (1, 2)]
    skipped = {}
    drop_mixed_models(items, [{"ae": "aa"}, {"ae": "bb"}], skipped)
    assert set(skipped) == {"ae", "tkf-a"} and "2 different ae models" in skipped["ae"]
    assert all(set(i.outputs) == {"raw", "tkf"} for i in items)
    same = [Scored("S01_A01_R01", 30.0, ref, ok, ref, ok, {"ae": ref}, {})]
    drop_mixed_models(same, [{"ae": "aa"}], skipped := {})
    assert not skipped and "ae" in same[0].outputs
