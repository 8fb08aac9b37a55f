"""The estimate stage on synthetic MHAD trees: schema, accuracy as simulated, and bad input."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import build_dataset

from mhad_ext.cli import main
from mhad_ext.core.skeletons import BODY_25
from mhad_ext.pipeline.config import load_pipeline
from mhad_ext.shards.dataset import open_dataset
from mhad_ext.synth.tree import generate_tree

pytestmark = pytest.mark.slow          # every test builds on a generated synthetic tree
STAGES = '--set=pipeline.stages=["mocap", "estimate"]'
ESTIMATE = 'pipeline.stages=["mocap", "estimate"]'


@pytest.fixture(scope="module")
def small_tree(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tree") / "mhad"
    generate_tree(root, {"subjects": 1, "actions": 3, "seconds": 1.5, "seed": 5, "workers": 2,
                         "errors": "plain"},
                  log=lambda *a: None, parts=["K01", "K01-colour"])   # colour: for MediaPipe
    return root


def test_estimate_schema_and_error_as_simulated(small_tree, tmp_path, capsys):
    rc = main(["build", "--raw-root", str(small_tree), "--out", str(tmp_path), "--stage",
               "estimate", "--no-progress", STAGES])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "estimate: done 3" in text
    assert "error against mocap before registration (nearest sampler, MHAD16, mm): mean" in text
    assert "joints > 200 mm off, per sampler: nearest" in text and "robust" in text
    ds = open_dataset(tmp_path / "mhad_extended" / load_pipeline().version, stage="estimate")
    seq = ds["S01_A02_R01"]
    assert seq.joint_names == BODY_25.joint_names and seq.units == "mm"
    assert seq.positions.shape[1:] == (25, 3) and seq.attrs["kinect"] == "K01"
    assert 29 < seq.fps < 31
    np.testing.assert_array_equal(np.isnan(seq.positions).any(-1), ~seq.mask)
    assert (seq.arrays["confidence"][~seq.mask] == 0).all()
    truth = np.load(small_tree / "Truth" / "truth_kin01_s01_a02_r01.npz")
    np.testing.assert_array_equal(seq.arrays["mocap_frame"], truth["mocap_frame"])
    err = np.linalg.norm(seq.positions - truth["body25_world_mm"], axis=-1)
    corrupted = truth["hidden"] | truth["jittered"] | truth["outlier"] | truth["swapped"]
    clean = seq.mask & ~corrupted & ~truth["missing"]
    hidden = seq.mask & truth["hidden"]
    assert clean.sum() > 500 and hidden.sum() > 10
    # an unoccluded keypoint lies on the body surface: within the thickest body radius
    # (the torso's 140 mm half-width) plus the simulated pixel noise at ~3 m (~1.5 px ≈ 10 mm)
    assert np.percentile(err[clean], 95) < 140 + 30
    assert np.median(err[hidden]) > 1.5 * np.median(err[clean])


def test_robust_sampler_cuts_gross_depth_errors(small_tree, tmp_path):
    summ = build_dataset(None, small_tree, tmp_path, ESTIMATE).summaries
    line = next(n for n in summ["estimate"].notes if n.startswith("joints > 200 mm"))
    pct = {m: float(v.split()[0]) for m, v in
           (part.split(" ", 1) for part in line.split(": ")[1].split(", "))}
    assert pct["robust"] < pct["nearest"]


def test_bad_inputs_are_counted_or_fail_naming_the_file(small_tree, tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(small_tree, raw)
    op = raw / "OpenPose" / "Kin01" / "S01" / "A01" / "R01"
    jsons = sorted(op.glob("*_keypoints.json"))
    jsons[3].unlink()                                        # a missing JSON frame
    jsons[4].write_text('{"version":1.3,"people":[]}')       # a JSON with no people
    doc = json.loads(jsons[5].read_text())                   # a keypoint outside the image
    for person in doc["people"]:
        person["pose_keypoints_2d"][0:3] = [900.0, 700.0, 0.9]
    jsons[5].write_text(json.dumps(doc))
    frames = raw / "Kinect" / "Kin01" / "S01" / "A01" / "R01"
    (frames / "kin_k01_s01_a01_r01_depth_00006.pgm").unlink()       # a missing depth frame
    a2 = raw / "Kinect" / "Kin01" / "S01" / "A02" / "R01" / "kin_k01_s01_a02_r01_depth_00002.pgm"
    a2.write_bytes(a2.read_bytes()[:1000])
    b = build_dataset(None, raw, tmp_path / "out", ESTIMATE)
    summ = b.summaries
    est = summ["estimate"]
    assert (est.done, est.failed) == (2, 1)
    seq_id, path, reason = est.failures[0]
    assert seq_id == "S01_A02_R01" and str(a2) in reason and "truncated" in reason.lower()
    seq = open_dataset(b.version_dir, stage="estimate")["S01_A01_R01"]
    counts = seq.attrs["metrics"]["counts"]
    assert counts["missing_json_frames"] == 1 and counts["missing_depth_frames"] == 1
    assert counts["frames_without_person"] >= 2 and counts["keypoints_off_image"] >= 1
    assert not seq.mask[3].any() and not seq.mask[4].any() and not seq.mask[6].any()
    assert np.isnan(seq.positions[3]).all()


def test_mediapipe_source_writes_the_same_schema(small_tree, tmp_path):
    pytest.importorskip("mediapipe", reason='mediapipe not installed (pip install "mhad-ext[pose]")')
    b = build_dataset(None, small_tree, tmp_path, ESTIMATE, "estimate.source=mediapipe")
    summ = b.summaries
    assert summ["estimate"].failed == 0
    seq = open_dataset(b.version_dir, stage="estimate")["S01_A01_R01"]
    assert seq.joint_names == BODY_25.joint_names and "mediapipe" in seq.source
    np.testing.assert_array_equal(np.isnan(seq.positions).any(-1), ~seq.mask)


def test_openpose_bin_failures_are_clear(small_tree, tmp_path, capsys):
    """--openpose-bin: a missing binary fails each sequence with the fix; no JSON dir, no run."""
    rc = main(["build", "--raw-root", str(small_tree), "--out", str(tmp_path / "o"), "--stage",
               "estimate", "--no-progress", STAGES, "--openpose-bin", str(tmp_path / "nope")])
    text = capsys.readouterr()
    assert rc == 2 and "openpose_bin needs a folder" in text.err
    rc = main(["build", "--raw-root", str(small_tree), "--out", str(tmp_path / "o"), "--stage",
               "estimate", "--no-progress", STAGES, "--openpose-bin", str(tmp_path / "nope"),
               f"--set=estimate.openpose_root=\"{tmp_path / 'json'}\""])
    out = capsys.readouterr().out
    assert rc == 1 and "estimate: done 0" in out and "failed 3" in out
    assert str(tmp_path / "nope") in out
