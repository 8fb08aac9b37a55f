"""The synthetic tree's calibrated error model (issue 15): each corruption appears at its rate and
run length, and the default build's final D-Mocap has the published release's error figures."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO, shared_data
from synth_poses import tpose

from mhad_ext.algorithms.camera import kinect_camera
from mhad_ext.core.errors import ConfigError
from mhad_ext.core.skeletons import BODY_25, MHAD16, MHAD_BVH
from mhad_ext.pipeline.config import load_pipeline
from mhad_ext.shards.dataset import open_dataset
from mhad_ext.synth.error_model import (
    CALIBRATION_ENV,
    HOLE_JOINTS,
    calibration,
    hole_params,
    sim_params,
    take_seconds,
)
from mhad_ext.synth.openpose_sim import KEYPOINT_RADIUS_MM, SimParams, simulate_keypoints
from mhad_ext.synth.render import HOLE_PARTS, KinectDepth, measure_depth, render_frame
from mhad_ext.synth.runs import check_run_params, run_lengths, run_mask
from mhad_ext.synth.tree import DEFAULT_PARTS, generate_tree, synthetic_params, take_lengths_s

K01 = kinect_camera("K01")
K = BODY_25.index


def _fraction_sd(fraction: float, run_frames: float, n_frames: int) -> float:
    """Standard deviation of the share of "on" frames of :func:`run_mask` over ``n_frames``
    (an alternating renewal process with geometric durations, means L on and M off: variance
    ≈ (σ_on²·M² + σ_off²·L²) / ((L + M)³ · n))."""
    L = run_frames
    M = L * (1 - fraction) / fraction
    return float(np.sqrt((L * (L - 1) * M ** 2 + M * (M - 1) * L ** 2) / ((L + M) ** 3 * n_frames)))


# ---------------------------------------------------------------------------- runs of frames

@pytest.mark.parametrize("fraction, run_frames", [(0.2, 8.0), (0.05, 3.0), (0.3, 1.0)])
def test_run_mask_has_its_fraction_and_run_length(fraction, run_frames):
    n = 200_000
    m = run_mask(np.random.default_rng(1), n, fraction, run_frames)
    assert abs(m.mean() - fraction) < 4 * _fraction_sd(fraction, run_frames, n) + 1e-3
    runs = run_lengths(m)
    assert abs(runs.mean() - run_frames) < 4 * run_frames / np.sqrt(len(runs)) + 0.05
    assert runs.min() >= 1


def test_run_mask_edge_cases():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert not run_mask(rng, 100, 0.0, 5.0).any()
    assert rng.bit_generator.state == state          # a fraction of 0 draws nothing
    assert run_lengths(np.array([1, 1, 0, 1, 0, 0, 1, 1, 1], bool)).tolist() == [2, 1, 3]
    assert check_run_params(0.9, 2.0) is not None    # gaps shorter than a frame
    with pytest.raises(ValueError, match="at least 1 frame"):
        run_mask(rng, 10, 0.1, 0.5)


# ------------------------------------------------------------------ OpenPose failure modes

def _still_tpose(n: int):
    """n frames of a T-pose facing K01, with empty depth (nothing hides anything)."""
    J = tpose((300.0, 0.0, 300.0))
    return np.repeat(J[None], n, axis=0), [np.zeros((480, 640), np.uint16)] * n


def test_wrong_pixel_and_missed_runs_have_their_per_joint_rates():
    n = 6000
    JJ, depths = _still_tpose(n)
    p = SimParams(dropout_rate=0.0, subject_miss_rate=0.0, spurious_person_rate=0.0,
                  outlier_rate=0.0, swap_rate=0.0, edge_jitter_rate=0.0,
                  wrong_pixel_fraction={"RWrist": 0.25, "LElbow": 0.08},
                  wrong_pixel_run_frames={"RWrist": 10.0, "LElbow": 4.0},
                  wrong_pixel_mm={"RWrist": 250.0, "LElbow": 400.0},
                  miss_fraction={"LWrist": 0.1}, miss_run_frames={"LWrist": 5.0})
    people, t = simulate_keypoints(K01, JJ, depths, p, seed=4)
    for joint, frac, run in (("RWrist", 0.25, 10.0), ("LElbow", 0.08, 4.0)):
        flags = t.wrong_pixel[:, K(joint)]
        assert abs(flags.mean() - frac) < 4 * _fraction_sd(frac, run, n), joint
        runs = run_lengths(flags)
        assert abs(runs.mean() - run) < 4 * run / np.sqrt(len(runs)) + 0.5, joint
    missed = t.missed[:, K("LWrist")]
    assert abs(missed.mean() - 0.1) < 4 * _fraction_sd(0.1, 5.0, n)
    assert np.all(t.missing[missed, K("LWrist")])
    others = [j for j in range(25) if j not in (K("RWrist"), K("LElbow"))]
    assert not t.wrong_pixel[:, others].any() and not t.missed[:, [K("RWrist")]].any()
    # a wrong pixel is another visible body part's, about the drawn distance away
    kp = np.stack([pp[0] for pp in people])
    B = t.uv_true_px
    f = np.flatnonzero(t.wrong_pixel[:, K("RWrist")])
    off_px = np.linalg.norm(kp[f, K("RWrist"), :2] - B[f, K("RWrist")], axis=-1)
    to_part = np.min(np.linalg.norm(kp[f, K("RWrist"), None, :2] - B[f], axis=-1)[:, others], axis=1)
    assert np.median(to_part) < 3 * p.pixel_noise_px and np.median(off_px) > 30
    clean = ~t.wrong_pixel[:, K("RWrist")]
    assert np.median(np.linalg.norm(kp[clean, K("RWrist"), :2] - B[clean, K("RWrist")], axis=-1)) < 4


def test_keypoint_drift_is_correlated_in_time():
    n = 4000
    JJ, depths = _still_tpose(n)
    p = SimParams(pixel_noise_px=0.0, pixel_drift_px_by_joint={"Neck": 4.0}, pixel_drift_rho=0.9,
                  subject_miss_rate=0.0, dropout_rate=0.0, spurious_person_rate=0.0,
                  outlier_rate=0.0)
    people, t = simulate_keypoints(K01, JJ, depths, p, seed=2)
    kp = np.stack([pp[0] for pp in people])
    d = kp[:, K("Neck"), 0] - t.uv_true_px[:, K("Neck"), 0]
    assert abs(d.std() - 4.0) < 0.6
    r1 = np.corrcoef(d[1:], d[:-1])[0, 1]
    assert abs(r1 - 0.9) < 0.05
    assert np.abs(kp[:, K("MidHip"), 0] - t.uv_true_px[:, K("MidHip"), 0]).max() < 1e-3


def test_per_joint_parameters_are_validated():
    with pytest.raises(ConfigError, match="RHand"):
        SimParams(wrong_pixel_fraction={"RHand": 0.1}, wrong_pixel_run_frames={"RHand": 3.0},
                  wrong_pixel_mm={"RHand": 200.0})
    with pytest.raises(ConfigError, match="wrong_pixel_mm"):
        SimParams(wrong_pixel_fraction={"RWrist": 0.1}, wrong_pixel_run_frames={"RWrist": 3.0})
    with pytest.raises(ConfigError, match="gaps shorter"):
        SimParams(miss_fraction={"RWrist": 0.95}, miss_run_frames={"RWrist": 2.0})
    with pytest.raises(ConfigError, match="swap_rates"):
        SimParams(swap_rates={"heads": 0.1})
    with pytest.raises(ConfigError, match="pixel_drift_rho"):
        SimParams(pixel_drift_rho=1.0)


# ------------------------------------------------------------------------- the depth sensor

def test_a_thin_limb_hole_reads_what_lies_behind_it():
    J = tpose((0.0, 0.0, 0.0))
    depth, part = render_frame(K01, J)
    wrist = MHAD_BVH.index("RightHand")
    measured = measure_depth(K01, J, depth, part, KinectDepth(), [wrist])
    uv, z = K01.project(J[[wrist]])
    u, v = np.rint(uv[0]).astype(int)
    assert part[v, u] in HOLE_PARTS[wrist] and abs(int(depth[v, u]) - z[0]) < 60
    # at the wrist the forearm is gone: the room is too far to read (0) or much deeper
    assert measured[v, u] == 0 or measured[v, u] > depth[v, u] + 500
    changed = measured != depth
    assert changed.sum() > 50
    assert np.all(np.isin(part[changed], HOLE_PARTS[wrist]))            # only that limb's pixels
    rows, cols = np.nonzero(changed)
    r_px = KinectDepth().hole_radius_mm * K01.K[0, 0] / z[0]
    assert np.hypot(rows - uv[0, 1], cols - uv[0, 0]).max() <= r_px + 1
    assert np.array_equal(measure_depth(K01, J, depth, part, KinectDepth(), []), depth)


def test_disparity_noise_and_quantisation():
    J = tpose((0.0, 0.0, 0.0))
    depth, part = render_frame(K01, J)
    model = KinectDepth(disparity_step_px=0.125, disparity_noise_px=0.0)
    q = measure_depth(K01, J, depth, part, model).astype(float)
    body = part >= 2
    z = depth[body].astype(float)
    step_mm = z ** 2 / (model.focal_baseline_px_mm * 8)          # one 1/8-px disparity step
    assert np.all(np.abs(q[body] - z) <= step_mm / 2 + 1.0)
    assert len(np.unique(q[body])) < len(np.unique(z))             # quantised
    noisy = measure_depth(K01, J, depth, part, KinectDepth(disparity_noise_px=0.1),
                          rng=np.random.default_rng(0)).astype(float)
    sd_mm = np.std(noisy[body] - z)
    expect = 0.1 * np.mean(z) ** 2 / model.focal_baseline_px_mm
    assert 0.7 * expect < sd_mm < 1.3 * expect
    with pytest.raises(ValueError, match="rng"):
        measure_depth(K01, J, depth, part, KinectDepth(disparity_noise_px=0.1))


# -------------------------------------------------------------------- a small tree, end to end

@pytest.fixture(scope="module")
def high_rate_tree(tmp_path_factory):
    """A front-only tree (1 subject, 2 actions, 6 s) with the committed model but raised rates
    for a few joints, so their rates can be checked with a useful tolerance."""
    base = tmp_path_factory.mktemp("calib")
    cal = json.loads(json.dumps(calibration()))
    cal["depth"]["hole_fraction"].update({"RWrist": 0.3, "LElbow": 0.2})
    cal["depth"]["hole_run_frames"].update({"RWrist": 8.0, "LElbow": 5.0})
    o = cal["openpose"]
    o["wrong_pixel_fraction"].update({"LWrist": 0.3})
    o["wrong_pixel_run_frames"].update({"LWrist": 6.0})
    o["wrong_pixel_mm"].update({"LWrist": 300.0})
    o["miss_fraction"].update({"RKnee": 0.15})
    o["miss_run_frames"].update({"RKnee": 4.0})
    o["swap_rates"] = {"arms": 0.0, "legs": 0.02}
    path = base / "calibration.json"
    path.write_text(json.dumps(cal))
    mp = pytest.MonkeyPatch()
    mp.setenv(CALIBRATION_ENV, str(path))
    try:
        root = generate_tree(base / "tree", {"subjects": 1, "actions": 2, "seconds": 6.0,
                                             "kinects": ["K01"], "workers": 1}, log=lambda *a: None,
                             parts=DEFAULT_PARTS)                  # depth and OpenPose, no colour
        truths = [dict(np.load(p)) for p in sorted((root / "Truth").glob("*.npz"))]
    finally:
        mp.undo()
    return root, cal, truths


@pytest.mark.slow
def test_small_tree_corruptions_at_their_rates(high_rate_tree):
    root, cal, truths = high_rate_tree
    n = sum(len(t["mocap_frame"]) for t in truths)
    assert len(truths) == 2 and n >= 2 * 175
    holes = cal["depth"]
    for joint in ("RWrist", "LElbow"):
        frac, run = holes["hole_fraction"][joint], holes["hole_run_frames"][joint]
        flags = [t["depth_hole"][:, K(joint)] for t in truths]
        share = sum(f.sum() for f in flags) / n
        assert abs(share - frac) < 4 * _fraction_sd(frac, run, n), (joint, share)
        runs = np.concatenate([run_lengths(f) for f in flags])
        assert 0.4 * run < runs.mean() < 2.0 * run, (joint, runs.mean())
    o = cal["openpose"]
    wrong = np.concatenate([t["wrong_pixel"][:, K("LWrist")] for t in truths])
    # flagged where the wrist was detected (present) and its decoy in view: nearly always
    assert abs(wrong.mean() - 0.3) < 4 * _fraction_sd(0.3, 6.0, n) + 0.03
    missed = np.concatenate([t["missed"][:, K("RKnee")] for t in truths])
    assert abs(missed.mean() - o["miss_fraction"]["RKnee"]) < 4 * _fraction_sd(0.15, 4.0, n) + 0.02
    swapped = np.concatenate([t["swapped"][:, K("RAnkle")] for t in truths])
    assert swapped.any() and not np.concatenate([t["swapped"][:, K("RWrist")] for t in truths]).any()
    # the holes are in the written depth: at the true wrist pixel it reads far deeper (or 0)
    t = truths[0]
    from mhad_ext.io.netpbm import read_pgm

    frames = sorted((root / "Kinect" / "Kin01" / "S01" / "A01" / "R01").glob("*_depth_*.pgm"))
    uv = np.rint(t["uv_true_px"][:, K("RWrist")]).astype(int)
    deeper = []
    for f, path in enumerate(frames):
        u, v = uv[f]
        if 0 <= u < 640 and 0 <= v < 480 and t["depth_at_true_mm"][f, K("RWrist")] > 0:
            d = int(read_pgm(path)[v, u])
            deeper.append((t["depth_hole"][f, K("RWrist")],
                           d == 0 or d > t["depth_at_true_mm"][f, K("RWrist")] + 100))
    deeper = np.array(deeper)
    assert deeper[deeper[:, 0], 1].mean() > 0.8 and deeper[~deeper[:, 0], 1].mean() < 0.05


@pytest.mark.slow
def test_the_right_side_is_hidden_more_than_the_left(high_rate_tree):
    _, _, truths = high_rate_tree
    hidden = np.concatenate([t["hidden"] for t in truths])
    right = hidden[:, [K(n) for n in ("RElbow", "RWrist", "RKnee", "RAnkle")]].mean()
    left = hidden[:, [K(n) for n in ("LElbow", "LWrist", "LKnee", "LAnkle")]].mean()
    assert right > 2 * left + 0.01, (right, left)


# ----------------------------------------------------------------------- take lengths, params

def test_take_lengths_follow_the_release_within_the_range():
    p = synthetic_params(load_pipeline().synthetic)
    assert p["seconds"] == [5.0, 30.0]
    s = take_lengths_s(p, 6)
    assert all(5.0 <= x <= 30.0 for x in s) and len(set(s)) == 6
    assert take_lengths_s(p, 6) == s                                     # seeded
    assert take_lengths_s({**p, "seed": 1}, 6) != s and sorted(take_lengths_s({**p, "seed": 1}, 6)) == sorted(s)
    from scipy.stats import norm

    many = take_seconds(1001, 5.0, 30.0, np.random.default_rng(0))
    mu, sd = calibration()["take_seconds"]["log_mean"], calibration()["take_seconds"]["log_sd"]
    a, b = (norm.cdf((np.log(x) - mu) / sd) for x in (5.0, 30.0))
    # the median of the release's log-normal truncated to [5, 30] s
    assert np.median(many) == pytest.approx(np.exp(mu + sd * norm.ppf((a + b) / 2)), abs=0.002)
    assert take_lengths_s({**p, "seconds": 2.0}, 3) == [2.0] * 3
    for bad in ([5.0], [30.0, 5.0], [0.1, 5.0], "long", True):
        with pytest.raises(ConfigError, match="synthetic.seconds"):
            synthetic_params({"seconds": bad})
    with pytest.raises(ConfigError, match="synthetic.kinects"):
        synthetic_params({"kinects": ["K03"]})
    with pytest.raises(ConfigError, match="synthetic.errors"):
        synthetic_params({"errors": "clean"})


def test_the_calibration_is_complete_and_read_by_the_generator():
    cal = calibration()
    assert set(hole_params()) <= set(HOLE_JOINTS)
    sim = sim_params()
    assert sim.wrong_pixel_fraction and sim.pixel_drift_px_by_joint and sim.edge_jitter_rate == 0
    assert sim.background_fraction and sim.on_silhouette_mm > 0
    # the generic modes the release does not show are off; nothing stands in for the release's
    # dropped samples but keypoints on the background
    assert sim.outlier_rate == sim.dropout_rate == sim.subject_miss_rate == 0
    assert not any(k.startswith("far_") for k in cal["openpose"])
    gains = cal["fit"]["gains"]          # per-joint rates only; the noise is not scaled
    assert set(gains) <= {"rate", "noise"} and gains.get("noise", 1.0) == 1.0
    src = cal["source"]
    assert src["subjects"] == [1, 2] and src["commit"] == "708ece7"
    assert "experiments/fit_synthetic_errors.py" in cal["generated_by"]


# ------------------------------------------------------------ the fit script, on a tiny input

def _fit_script():
    import importlib.util

    path = REPO / "experiments" / "fit_synthetic_errors.py"
    spec = importlib.util.spec_from_file_location("fit_synthetic_errors", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tiny_release(T: int = 60):
    """One take as the release stores it: (D-Mocap, mocap, world mocap) (T, 16, 3) mm, with the
    right wrist lifted to the camera (a depth of 0) in frames 10–15, the left wrist filled
    linearly in frames 30–35, and each joint's D-Mocap debiased over all its frames."""
    rng = np.random.default_rng(3)
    stand = MHAD16_STAND_MM + np.array([700.0, 0.0, 700.0])     # about 2.4–2.9 m from K01
    world = stand[None] + rng.normal(0.0, 5.0, (T, 1, 3)).cumsum(axis=0) * [1, 0, 1]
    to_world = world[:, :1] * [1, 0, 1]
    ref = world - to_world                                        # root at X = Z = 0
    raw = ref + 40.0 + rng.normal(0.0, 12.0, ref.shape)
    wr, wl = MHAD16.index("RWrist"), MHAD16.index("LWrist")
    raw[10:16, wr] = K01.centre_world_mm - to_world[10:16, 0]     # depth 0: lifted to the camera
    line = np.linspace(0.0, 1.0, 8)[1:-1, None]
    raw[30:36, wl] = raw[29, wl] + line * (raw[36, wl] - raw[29, wl])
    dmocap = raw - (raw - ref).mean(axis=0)                       # the release's debias
    dropped = np.zeros((T, 16), bool)
    dropped[10:16, wr] = dropped[30:36, wl] = True
    return (dmocap, ref, world), dropped


#: A standing MHAD16 skeleton, mm (root, hips, knees, ankles, toes, neck, shoulders, elbows,
#: wrists), in MHAD16 order.
MHAD16_STAND_MM = np.array([
    [0, 950, 0], [-90, 940, 0], [-95, 500, 10], [-100, 80, 0], [-100, 20, 130],
    [90, 940, 0], [95, 500, 10], [100, 80, 0], [100, 20, 130], [0, 1450, 0],
    [-180, 1420, 0], [-200, 1130, 40], [-200, 880, 120], [180, 1420, 0], [200, 1130, 40],
    [200, 880, 120]], dtype=float)


def test_fit_script_masks_what_estimate_drops_and_redebiases_the_rest():
    fit = _fit_script()
    take, dropped = _tiny_release()
    kept, _ = fit.kept_by_estimate(*take)
    assert np.array_equal(kept, ~dropped)
    m = fit.measure([take])
    pj = m["per_joint"]
    assert pj["RWrist"]["no_reading_fraction"] == pytest.approx(6 / 60)
    assert pj["RWrist"]["no_reading_run_frames"] == pytest.approx(6.0)
    assert pj["LWrist"]["linear_fraction"] == pytest.approx(6 / 60, abs=1 / 60)
    assert pj["LWrist"]["no_reading_fraction"] == 0      # a filled gap is a miss, not a dropped depth
    # the oracle: re-debias over the kept samples, as the debias stage does, then the figures
    X, R, _ = take
    d = X - R
    d = d - np.array([[d[~dropped[:, j], j].mean(axis=0) for j in range(16)]])
    e = np.where(~dropped, np.linalg.norm(d, axis=-1), np.nan)
    f = m["figures"]
    assert f["coverage"] == pytest.approx(1 - 12 / (60 * 16))
    assert f["mean_mm"] == pytest.approx(np.nanmean(e), rel=1e-9)
    assert f["median_mm"] == pytest.approx(np.nanmedian(e), rel=1e-9)
    assert f["joint_mean_mm"] == pytest.approx(np.mean(np.nanmean(e, axis=0)), rel=1e-9)
    assert f["max_mm"] == pytest.approx(np.nanmax(e)) and f["max_mm"] < 100
    # as published, the lifted wrist is kept, more than a metre off
    pub = m["figures_as_published"]
    assert pub["coverage"] == 1.0 and pub["max_mm"] > 1000
    params = fit.parameters(m, {"rate": {n: 1.0 for n in MHAD16.joint_names}})
    assert params["openpose"]["background_fraction"]["RWrist"] == pytest.approx(0.1)
    assert "far_pixel_fraction" not in params["openpose"]
    SimParams(**{k: tuple(v) if isinstance(v, list) else v
                 for k, v in params["openpose"].items()})             # a valid model


# ----------------------------------------------------- the simulator's physically placed errors

def _rendered_tpose(n: int):
    J = tpose((300.0, 0.0, 300.0))
    depth, _ = render_frame(K01, J)
    return np.repeat(J[None], n, axis=0), [depth] * n


def _quiet(**kw) -> SimParams:
    return SimParams(dropout_rate=0.0, subject_miss_rate=0.0, spurious_person_rate=0.0,
                     outlier_rate=0.0, swap_rate=0.0, edge_jitter_rate=0.0, **kw)


@pytest.mark.slow
def test_keypoints_on_the_background_read_the_room_and_noise_stays_on_the_limb():
    n = 1500
    JJ, depths = _rendered_tpose(n)
    p = _quiet(pixel_noise_px=1.0, pixel_drift_px_by_joint={"RWrist": 9.0}, on_silhouette_mm=50.0,
               background_fraction={"LWrist": 0.3}, background_run_frames={"LWrist": 4.0})
    people, t = simulate_keypoints(K01, JJ, depths, p, seed=5)
    kp = np.stack([pp[0] for pp in people])
    depth = depths[0]

    def depth_at(k):
        u, v = np.rint(kp[:, k, :2]).astype(int).T
        return depth[v, u].astype(float)

    lw, rw = K("LWrist"), K("RWrist")
    off = t.jittered[:, lw]
    assert abs(off.mean() - 0.3) < 4 * _fraction_sd(0.3, 4.0, n) + 0.02
    z = t.z_true_mm[0]
    d = depth_at(lw)
    assert np.all((d[off] == 0) | (d[off] > z[lw] + 1000))             # the room, or no reading
    assert np.all(np.abs(d[~off] - z[lw]) < 150)                        # else on the wrist
    # drift of 9 px would leave a wrist (about 8 px wide here) half the time: it stays on it
    # (but where the 6 digits OpenPose writes round a keypoint onto the next pixel)
    d = depth_at(rw)
    assert ((d > 0) & (d <= z[rw] + KEYPOINT_RADIUS_MM[rw] + 50.0 + 1)).mean() > 0.995
    moved = np.linalg.norm(kp[:, rw, :2] - t.uv_true_px[:, rw], axis=-1)
    assert np.median(moved) > 2.0                                       # it still drifts


def test_a_far_wrong_pixel_lies_its_drawn_distance_off_not_on_the_nearest_part():
    n = 400
    JJ, depths = _rendered_tpose(n)
    p = _quiet(pixel_noise_px=0.0, wrong_pixel_fraction={"RWrist": 0.5},
               wrong_pixel_run_frames={"RWrist": 20.0}, wrong_pixel_mm={"RWrist": 2600.0},
               wrong_pixel_spread_by_joint={"RWrist": 0.0})
    people, t = simulate_keypoints(K01, JJ, depths, p, seed=1)
    kp = np.stack([pp[0] for pp in people])
    k = K("RWrist")
    f = np.flatnonzero(t.wrong_pixel[:, k] & ~t.missing[:, k])
    assert len(f) > 50
    off_px = np.linalg.norm(kp[f, k, :2] - t.uv_true_px[f, k], axis=-1)
    inside = (kp[f, k, 0] > 0) & (kp[f, k, 0] < 639) & (kp[f, k, 1] > 0) & (kp[f, k, 1] < 479)
    want_px = 2600.0 * K01.K[0, 0] / t.z_true_mm[f, k]
    assert inside.any() and np.allclose(off_px[inside], want_px[inside], rtol=0.01)
    # no body part of a T-pose lies 2.6 m from its wrist: the old model capped it at the body
    body = np.linalg.norm(JJ[0] - JJ[0, MHAD_BVH.index("RightHand")], axis=-1).max()
    assert body < 2600.0 / (1 + 0.25)


# ----------------------------------------------------------------- the default build's figures

#: The release's front set, S01–S02, on the samples mhad_ext keeps and re-debiased over them
#: (experiments/fit_synthetic_errors.py, measure; test_release_figures_on_equal_footing
#: re-measures them where the release is present): the oracle the default build is held to.
RELEASE_EQUAL_FOOTING = {"mean_mm": 58.64, "median_mm": 40.29, "gross_fraction": 0.0279,
                         "coverage": 0.9816}
#: The band: relative tolerance around the release's figure.
BAND = {"mean_mm": 0.20, "median_mm": 0.25, "gross_fraction": 0.30}


@pytest.mark.slow
def test_release_figures_on_equal_footing():
    root = shared_data("mhad-d-mocap-dev")
    fit = _fit_script()
    import tempfile

    with tempfile.TemporaryDirectory() as work:
        m = fit.measure(fit.release_takes(root, Path(work)))
    f = m["figures"]
    for key, value in RELEASE_EQUAL_FOOTING.items():
        assert f[key] == pytest.approx(value, abs=0.01 if key.endswith("_mm") else 1e-4), key
    pub = m["figures_as_published"]     # docs/formats.md §3 and the old card: 96.3 mm, 43.3 mm
    assert pub["mean_mm"] == pytest.approx(96.265, abs=0.01) and pub["coverage"] == 1.0
    assert pub["max_mm"] == pytest.approx(5724.4, abs=0.1)


def test_default_build_keeps_the_release_error_figures(default_out):
    config = load_pipeline()
    version_dir = default_out / config.dataset / config.version
    errs = []
    for seq in open_dataset(version_dir, stage="debias"):
        e = np.linalg.norm(seq.positions.astype(np.float64) - seq.reference_positions, axis=-1)
        errs.append(np.where(seq.mask & seq.reference_mask, e, np.nan))
    e = np.concatenate(errs)
    flat = e[np.isfinite(e)]
    got = {"mean_mm": flat.mean(), "median_mm": np.median(flat),
           "gross_fraction": (flat > 200.0).mean(), "coverage": np.isfinite(e).mean()}
    for key, tol in BAND.items():
        want = RELEASE_EQUAL_FOOTING[key]
        assert abs(got[key] - want) <= tol * want, (key, got[key], want)
    assert abs(got["coverage"] - RELEASE_EQUAL_FOOTING["coverage"]) < 0.03, got["coverage"]
    # the card states this build's own figures beside the release's
    from mhad_ext.outputs.card import render_card

    card = render_card(version_dir)
    assert f"| mean joint error | {RELEASE_EQUAL_FOOTING['mean_mm']:.1f} mm | {got['mean_mm']:.1f} mm |" in card
    # the Tobit KF (no model needed) stays near raw: the far samples it clipped in the old model
    # are the ones estimate drops, so what is left for it to clip is the wrong pixels' runs
    from mhad_ext.evaluation.score import scored_stage

    results = scored_stage(version_dir, "evaluate").results
    assert abs(results["tkf"]["mpjpe_mm"] / results["raw"]["mpjpe_mm"] - 1) < 0.05


# ------------------------------------------------------------ the docs quote the results file

def test_synthetic_md_and_readme_quote_the_seed_figures():
    """SYNTHETIC.md (the tree's, from the calibration) and README.md print the figures that
    ``experiments/fit_synthetic_errors.py --seeds`` measured and wrote into the calibration."""
    from mhad_ext.synth.error_model import calibration_markdown

    cal = calibration()
    got = cal["default_build_figures"]
    assert len(got["seeds"]) >= 5 and "--seeds" in got["measured_by"]
    s = got["summary"]
    for key in ("mean_mm", "median_mm", "gross_fraction"):
        assert s[key]["every_seed_inside"], key
        lo, hi = s[key]["band"]
        assert all(lo <= f[key] <= hi for f in got["seeds"].values()), key
        values = np.array([f[key] for f in got["seeds"].values()])
        assert s[key]["mean"] == pytest.approx(values.mean(), abs=1e-4)
        assert s[key]["sd"] == pytest.approx(values.std(ddof=1), abs=1e-4)
    md = calibration_markdown(cal)
    rel = cal["release_figures"]
    assert (f"| published S01–S02, same samples and debias as mhad_ext | {rel['mean_mm']:.1f} | "
            f"{rel['joint_mean_mm']:.1f} | {rel['median_mm']:.1f} | {rel['gross_fraction']:.2%} |") in md
    for seed, f in got["seeds"].items():
        assert (f"| default build, seed {seed} | {f['mean_mm']:.1f} | {f['joint_mean_mm']:.1f} | "
                f"{f['median_mm']:.1f} | {f['gross_fraction']:.2%} |") in md
    readme = (REPO / "README.md").read_text()
    readme = " ".join(re.sub(r"<!--.*?-->", "", readme).split())   # as it renders
    n = len(got["seeds"])
    want = (f"over {n} seeds the mean joint error is {s['mean_mm']['mean']:.1f} ± "
            f"{s['mean_mm']['sd']:.1f} mm (the published release on the same samples: "
            f"{rel['mean_mm']:.1f}), the median {s['median_mm']['mean']:.1f} ± "
            f"{s['median_mm']['sd']:.1f} ({rel['median_mm']:.1f}), "
            f"{100 * s['gross_fraction']['mean']:.1f} ± {100 * s['gross_fraction']['sd']:.1f} % "
            f"of joints are more than 200 mm off ({100 * rel['gross_fraction']:.1f} %) and "
            f"{100 * s['coverage']['mean']:.1f} % of the samples are present "
            f"({100 * rel['coverage']:.1f} %)")
    assert want in readme, want
