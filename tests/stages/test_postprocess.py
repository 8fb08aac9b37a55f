"""hampel → match → sync → register → debias: end to end on synthetic trees, and bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import build_dataset

from mhad_ext.core.errors import StageError
from mhad_ext.core.sequence import Sequence
from mhad_ext.core.skeletons import MHAD16
from mhad_ext.pipeline.stage import StageContext, get_stage
from mhad_ext.shards.dataset import open_dataset
from mhad_ext.stages.sync import reference_at_kinect_frames
from mhad_ext.synth.tree import DEFAULT_PARTS, generate_tree

CHAIN = 'pipeline.stages=["mocap", "estimate", "hampel", "match", "sync", "register", "debias"]'
TREE = {"subjects": 1, "actions": 3, "seconds": 1.5, "seed": 7, "workers": 2, "errors": "plain"}


def mean_error(ds_path, stage, field="positions"):
    errs = []
    for seq in open_dataset(ds_path, stage=stage):
        e = np.linalg.norm(seq.arrays[field] - seq.reference_positions, axis=-1)
        errs.append(e[seq.mask & seq.reference_mask])
    return float(np.mean(np.concatenate(errs)))


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    root = tmp_path_factory.mktemp("trees")
    # the parts the default pipeline reads (the front Kinect's depth and OpenPose JSON)
    exact = generate_tree(root / "exact", TREE, log=lambda *a: None, parts=DEFAULT_PARTS)
    drift = generate_tree(root / "drift", {**TREE, "calib_error_deg": 3.0,
                                           "calib_error_mm": 40.0}, log=lambda *a: None,
                          parts=DEFAULT_PARTS)
    return exact, drift


@pytest.mark.slow
def test_full_chain_reports_per_joint_error(trees, tmp_path):
    b = build_dataset(None, trees[0], tmp_path, CHAIN)
    summ = b.summaries
    assert all(s.failed == 0 and s.done == 3 for s in summ.values())
    final = summ["debias"].notes
    assert final[0].startswith("final D-Mocap against mocap: mean joint error")
    assert all(j in final[1] for j in MHAD16.joint_names)
    seq = open_dataset(b.version_dir)["S01_A02_R01"]
    assert seq.joint_names == MHAD16.joint_names and seq.reference == "reference"
    assert seq.positions.shape == seq.reference_positions.shape
    R = seq.arrays["R"]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert seq.arrays["bias_offsets_mm"].shape == (16, 3)
    # each stage helps on average: register and debias bring the D-Mocap closer to the mocap
    e_sync, e_reg = mean_error(b.version_dir, "sync"), mean_error(b.version_dir, "register")
    e_final = mean_error(b.version_dir, "debias")
    assert e_final < e_reg < e_sync


@pytest.mark.slow
def test_register_recovers_a_drifted_calibration(trees, tmp_path):
    exact, drift = trees
    b0 = build_dataset(None, exact, tmp_path / "exact", CHAIN)
    b1 = build_dataset(None, drift, tmp_path / "drift", CHAIN)
    before_exact = mean_error(b0.version_dir, "sync")
    before = mean_error(b1.version_dir, "sync")
    after = mean_error(b1.version_dir, "register")
    after_exact = mean_error(b0.version_dir, "register")
    assert before > 1.5 * before_exact         # 3° and 4 cm of drift: far off before register
    assert after < after_exact + 5             # after it, as good as the exact calibration
    rot = open_dataset(b1.version_dir)["S01_A01_R01"].arrays["R"]
    angle = np.degrees(np.arccos((np.trace(rot) - 1) / 2))
    assert 2.0 < angle < 4.0


@pytest.mark.slow
def test_per_subject_registration_shares_one_motion(trees, tmp_path):
    b = build_dataset(None, trees[0], tmp_path, CHAIN, "register.mode=\"subject\"")
    assert b.summaries["register"].done == 3
    Rs = [s.arrays["R"] for s in open_dataset(b.version_dir, stage="register")]
    for R in Rs[1:]:
        np.testing.assert_array_equal(R, Rs[0])


@pytest.mark.slow
def test_per_subject_registration_reads_each_sequence_once(trees, tmp_path, monkeypatch):
    """mode=subject fits one Kabsch per subject: the register stage reads each of the subject's
    sync shards once (it read them once per member before, N² reads), and each member's shard
    holds what register_group gives on the sync shards."""
    from mhad_ext.algorithms.geometry import register_group
    from mhad_ext.pipeline import task

    build_dataset(None, trees[0], tmp_path, CHAIN, "register.mode=\"subject\"", stage="sync")
    reads = []

    def counting_read(path, seq_id, *args, **kwargs):
        reads.append(seq_id)
        return read(path, seq_id, *args, **kwargs)
    read = task.read_sequence
    monkeypatch.setattr(task, "read_sequence", counting_read)
    b = build_dataset(None, trees[0], tmp_path, CHAIN, "register.mode=\"subject\"")
    assert b.summaries["register"].done == 3 and b.summaries["sync"].skipped == 3
    assert sorted(reads) == sorted(["S01_A01_R01", "S01_A02_R01", "S01_A03_R01"] * 2)  # +debias
    sync = list(open_dataset(b.version_dir, stage="sync"))
    aligned, R, t, _ = register_group([(s.positions, s.reference_positions,
                                        s.mask & s.reference_mask) for s in sync])
    for s, expected in zip(sync, aligned):
        got = open_dataset(b.version_dir, stage="register")[s.id]
        np.testing.assert_array_equal(got.positions, expected.astype(np.float32))
        np.testing.assert_array_equal(got.arrays["R"], R)
        np.testing.assert_array_equal(got.arrays["t_mm"], t)


def _seq(positions, reference, mask=None, ref_mask=None):
    T, J = positions.shape[:2]
    mask = np.isfinite(positions).all(-1) if mask is None else mask
    ref_mask = np.isfinite(reference).all(-1) if ref_mask is None else ref_mask
    return Sequence("S01_A01_R01", {
        "time_s": np.arange(T) / 30.0, "positions": positions.astype(np.float32), "mask": mask,
        "reference": reference.astype(np.float32), "reference_mask": ref_mask},
        MHAD16.joint_names, MHAD16.parents, 30.0, "test", reference="reference",
        position_fields=("positions", "reference"))


def run_stage(name, inputs, **params):
    spec = get_stage(name)
    return spec.compute(StageContext("S01_A01_R01", {**spec.defaults, **params}, inputs))


def test_debias_removes_an_injected_offset_exactly():
    rng = np.random.default_rng(0)
    ref = rng.normal(0, 300, (40, 16, 3)).astype(np.float32).astype(np.float64)
    offset = rng.normal(0, 50, (16, 3))
    out = run_stage("debias", {"register": _seq(ref + offset, ref)})
    np.testing.assert_allclose(out.arrays["bias_offsets_mm"], offset, atol=1e-3)
    np.testing.assert_allclose(out.positions, ref, atol=1e-3)


def test_all_nan_joint_is_kept_missing_and_reported():
    rng = np.random.default_rng(1)
    ref = rng.normal(0, 300, (30, 16, 3))
    est = ref + rng.normal(0, 10, ref.shape)
    est[:, MHAD16.index("LWrist")] = np.nan
    out = run_stage("debias", {"register": _seq(est, ref)})
    assert out.attrs["metrics"]["joints_not_corrected"] == ["LWrist"]
    assert np.isnan(out.positions[:, MHAD16.index("LWrist")]).all()
    assert not out.mask[:, MHAD16.index("LWrist")].any()


def test_degenerate_registration_fails_clearly():
    T = 20
    line = np.zeros((T, 16, 3))
    line[..., 0] = np.arange(16) * 100.0          # every joint on one line: rotation undefined
    with pytest.raises(StageError, match="(?i)collinear"):
        run_stage("register", {"sync": _seq(line, line + 5.0)})


def test_hampel_on_short_sequences():
    from mhad_ext.algorithms.filters import hampel_filter

    x = np.arange(5.0)[:, None] * np.ones((1, 3))
    filtered, replaced = hampel_filter(x, 7)     # shorter than the window: shrunk windows
    np.testing.assert_array_equal(filtered, x)
    assert not replaced.any()
    with pytest.raises(StageError, match="(?i)short|fewer"):
        hampel_filter(np.zeros((2, 3)), 7)


def test_sync_masks_frames_without_reference_and_time_disagreement():
    mocap = np.random.default_rng(2).normal(0, 100, (480, 16, 3))
    t_mocap = 10.0 + np.arange(480) / 480.0
    t_kin = 10.0 + np.arange(30) / 30.0
    frame = np.rint((t_kin - 10.0) * 480).astype(int)
    frame[5] = -1                      # no correspondence
    frame[7] = 600                     # beyond the mocap: a mismatched length
    frame[9] += 48                     # 100 ms away from its time stamp
    ref, valid, offset = reference_at_kinect_frames(mocap, t_mocap, t_kin, frame)
    assert list(np.flatnonzero(~valid)) == [5, 7, 9]
    assert np.isnan(ref[[5, 7, 9]]).all() and np.isfinite(ref[valid]).all()
    np.testing.assert_array_equal(ref[3], mocap[frame[3]])
    assert offset[9] == pytest.approx(100.0)
    ref_i, valid_i, _ = reference_at_kinect_frames(mocap, t_mocap, t_kin, frame,
                                                   method="interpolate")
    np.testing.assert_allclose(ref_i[3], mocap[frame[3]], atol=1e-9)   # on a mocap sample


@pytest.mark.parametrize("bvh_toe", ["site", "toebase"])
@pytest.mark.parametrize("bvh_neck", ["shoulder_midpoint", "neck_joint"])
def test_sync_picks_frames_before_mapping_them_with_the_same_result(bvh_toe, bvh_neck):
    """The sync stage maps only the mocap frames the correspondences pick to MHAD16; its
    reference must equal the plain way, every frame mapped first, exactly (NaN and missing,
    out-of-range and far-off correspondences included)."""
    from mhad_ext.core.skeletons import MHAD_BVH, bvh_to_mhad16

    rng = np.random.default_rng(3)
    n_kin = 40
    x = rng.normal(0, 300, (n_kin * 16, 35, 3)).astype(np.float32)
    x[100, MHAD_BVH.index("LeftForeArm")] = np.nan     # a lost marker: LElbow
    mocap = Sequence("S01_A01_R01", {"time_s": np.arange(n_kin * 16) / 480.0, "positions": x,
                                     "mask": np.isfinite(x).all(-1)},
                     MHAD_BVH.joint_names, MHAD_BVH.parents, 480.0, "test")
    frame = np.arange(n_kin) * 16
    frame[[3, 4, 5, 6]] = [-1, n_kin * 16 + 5, 100, frame[6] + 48]
    t_kin = np.arange(n_kin) / 30.0
    t_kin[5] = 100 / 480.0
    est = rng.normal(0, 300, (n_kin, 16, 3)).astype(np.float32)
    match = Sequence("S01_A01_R01", {"time_s": t_kin, "positions": est,
                                     "mask": np.ones((n_kin, 16), bool), "mocap_frame": frame},
                     MHAD16.joint_names, MHAD16.parents, 30.0, "test",
                     array_units={"mocap_frame": "frame"})
    out = run_stage("sync", {"match": match, "mocap": mocap}, bvh_toe=bvh_toe, bvh_neck=bvh_neck)
    plain, valid, offset = reference_at_kinect_frames(
        bvh_to_mhad16(x, bvh_toe, bvh_neck), mocap.time_s, t_kin, frame)
    ref_mask = valid[:, None] & np.isfinite(plain).all(-1)
    plain[~ref_mask] = np.nan
    np.testing.assert_array_equal(out.arrays["reference"], plain.astype(np.float32))
    np.testing.assert_array_equal(out.arrays["reference_mask"], ref_mask)
    np.testing.assert_array_equal(out.arrays["time_offset_ms"], offset)
    assert ref_mask.sum() > 30 and not ref_mask[[3, 4, 6]].any() and not ref_mask[5].all()


@pytest.mark.slow
def test_fused_chain_writes_what_the_stages_built_one_by_one_write(trees, tmp_path,
                                                                    monkeypatch):
    """The engine runs estimate → debias as one fused run, each stage's output handed to the
    next in memory (only the mocap shard is read, by sync); building the stages one by one
    (each reading its input from its shard) must give the same shards: the same bytes,
    content hash, statistics and metrics."""
    import json

    from mhad_ext.pipeline import task

    reads = []

    def counting_read(path, seq_id, *args, **kwargs):
        reads.append(Path(path).parent.name)
        return read(path, seq_id, *args, **kwargs)
    read = task.read_sequence
    monkeypatch.setattr(task, "read_sequence", counting_read)
    fused = build_dataset(None, trees[0], tmp_path / "fused", CHAIN)
    assert set(reads) == {"mocap"} and len(reads) == fused.summaries["debias"].done
    monkeypatch.undo()
    stages = ["mocap", "estimate", "hampel", "match", "sync", "register", "debias"]
    for s in stages:
        plain = build_dataset(None, trees[0], tmp_path / "plain", CHAIN, stage=s)
        assert plain.summaries[s].done == fused.summaries[s].done > 0
    rows = [json.loads((b.version_dir / "manifest.json").read_text())["stages"]
            for b in (fused, plain)]
    for s in stages:
        a, b = rows[0][s]["sequences"], rows[1][s]["sequences"]
        assert sorted(a) == sorted(b)
        for sid in a:
            for key in ("sha256", "content_hash", "stats", "metrics", "n_frames"):
                assert a[sid][key] == b[sid][key], (s, sid, key)
