"""The synthetic MHAD-format tree: the readers read it like real MHAD, and it is consistent."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO

import mhad_ext
from mhad_ext.algorithms.camera import Camera
from mhad_ext.cli import main
from mhad_ext.core.errors import ConfigError
from mhad_ext.core.skeletons import MHAD_BVH
from mhad_ext.io.bvh import forward_kinematics, read_bvh
from mhad_ext.io.mhad_layout import discover
from mhad_ext.io.mhad_parse import (
    read_correspondences,
    read_extrinsics,
    read_intrinsics,
    read_optical_mocap,
    read_timestamps,
)
from mhad_ext.io.netpbm import read_pgm
from mhad_ext.io.openpose_json import read_openpose_folder
from mhad_ext.stages import load_pipeline
from mhad_ext.stages.runner import make_build, resolve_raw_root
from mhad_ext.synth.render import joint_radius_mm
from mhad_ext.synth.tree import (
    ensure_synthetic_tree,
    generate_tree,
    parts_read_by,
    synthetic_tree_path,
    tree_parts,
)


@pytest.fixture(scope="session")
def tree() -> Path:
    """The default pipeline's synthetic tree (generated once, cached like `make mhad-extended`):
    the parts the default pipeline reads, the front Kinect's depth (a cache filled before the
    tree had parts holds every part)."""
    config = load_pipeline()
    return ensure_synthetic_tree(config.synthetic, parts_read_by(config.params["estimate"]),
                                 log=lambda *a: None)


def test_layout_is_read_like_real_mhad(tree, capsys):
    layout = discover(tree)
    ids = [k.id for k in layout.sequences]
    assert ids == [f"S0{s}_A0{a}_R01" for s in (1, 2) for a in (1, 2, 3)]
    assert "K01" in layout.kinects and "K01" in tree_parts(json.loads(
        (tree / "synthetic.json").read_text()))
    assert layout.missing() == {}
    capsys.readouterr()
    assert main(["check-raw", "--raw-root", str(tree)]) == 0    # every file of its parts
    assert ": COMPLETE" in capsys.readouterr().out
    meta = json.loads((tree / "synthetic.json").read_text())
    assert "SYNTHETIC" in (tree / "SYNTHETIC.md").read_text().splitlines()[0]
    key = layout.sequences[1]
    motion = read_bvh(layout.bvh(key))
    assert motion.skeleton.names == MHAD_BVH.joint_names and motion.fps == pytest.approx(480)
    seconds = [s["seconds"] for s in meta["sequences"]]
    assert all(5.0 <= x <= 30.0 for x in seconds) and len(set(seconds)) == 6  # like real takes
    n_mocap = int(round(seconds[1] * 480))
    assert motion.n_frames == meta["sequences"][1]["mocap_frames"] == n_mocap
    opt = read_optical_mocap(layout.optical(key))
    assert opt.markers_mm.shape == (n_mocap, 43, 3) and 0 < (~opt.mask).mean() < 0.1
    for kin in ("K01",):          # the rear Kinect and the colour: test_parts_... below
        n = meta["sequences"][1][f"{kin}_frames"]
        assert len(layout.depth_frames(key, kin)) == n
        idx, t = read_timestamps(layout.timestamps(key, kin))
        corr = read_correspondences(layout.correspondences(key, kin), n_mocap_frames=n_mocap)
        assert n >= 5 * 30 - 3           # at least 5 s at 30 Hz
        assert len(idx) == len(corr.mocap_frame) == n
        # time stamps and correspondences agree: the mocap frame is the nearest in time
        np.testing.assert_array_less(np.abs(opt.time_s[corr.mocap_frame] - t), 0.5 / 480 + 1e-6)
        ops = read_openpose_folder(tree / "OpenPose" / f"Kin{kin[1:]}" / "S01" / "A02" / "R01",
                                   n_frames=n)
        assert len(ops.people) == n and not ops.missing_frames
        assert sum(len(p) >= 1 for p in ops.people) >= 0.9 * n   # the subject is mostly detected


TINY = ["synthetic.subjects=1", "synthetic.actions=1", "synthetic.seconds=0.5", "synthetic.seed=4"]
REAR = REPO / "pipelines" / "mhad_extended_rear.toml"


def _digest(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _rear_or_colour(rel: str) -> bool:
    """A file of the rear Kinect's parts or a colour frame (the calibration has both Kinects)."""
    return rel.endswith(".ppm") or ("kin02" in rel.lower() and not rel.startswith("Calibration"))


@pytest.mark.slow
def test_parts_come_when_a_pipeline_reads_them(tmp_path, monkeypatch, capsys):
    """The default pipeline's tree holds the front Kinect's depth part and no rear or colour
    file; the rear pipeline adds the rear Kinect's part and a MediaPipe source the colour,
    without rewriting a byte of what is there; the grown tree equals a tree generated with
    those parts at once; and a default build stays up to date (its raw fingerprints cover the
    files it reads, by content)."""
    monkeypatch.setenv("MHAD_EXT_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("MHAD_ROOT", raising=False)
    quiet = lambda *a: None  # noqa: E731
    config = load_pipeline(None, TINY)
    tree, _ = resolve_raw_root(None, config, generate=True, log=quiet)
    front = _digest(tree)
    assert not [rel for rel in front if _rear_or_colour(rel)]
    n = json.loads((tree / "synthetic.json").read_text())["sequences"][0]["K01_frames"]
    assert sum(rel.endswith(".pgm") for rel in front) == n > 10
    assert sum(rel.startswith("OpenPose/Kin01/") for rel in front) == n
    assert json.loads((tree / "synthetic.json").read_text())["parts"] == ["K01"]
    assert main(["check-raw", "--raw-root", str(tree)]) == 0
    assert ": COMPLETE" in capsys.readouterr().out
    out = tmp_path / "out"
    result = mhad_ext.build(None, out=out, overrides=TINY, report=False, log=quiet)
    assert result.ok and result.raw_root == tree

    rear_config = load_pipeline(REAR, TINY)
    assert resolve_raw_root(None, rear_config, generate=True, log=quiet)[0] == tree
    rear = _digest(tree)
    assert sum(rel.endswith(".pgm") and "Kin02/" in rel for rel in rear) > 10
    assert sum(rel.startswith("OpenPose/Kin02/") for rel in rear) > 10
    assert not [rel for rel in rear if rel.endswith(".ppm")]
    mediapipe = load_pipeline(None, [*TINY, "estimate.source=mediapipe"])
    assert resolve_raw_root(None, mediapipe, generate=True, log=quiet)[0] == tree
    grown = _digest(tree)
    assert sum(rel.endswith(".ppm") and "Kin01/" in rel for rel in grown) == n
    assert not [rel for rel in grown if rel.endswith(".ppm") and "Kin02/" in rel]
    # nothing already there was rewritten (the description files list the new parts)
    described = {"synthetic.json", "SYNTHETIC.md"}
    assert {k: v for k, v in grown.items() if k in front and k not in described} == {
        k: v for k, v in front.items() if k not in described}
    # the same bytes as a tree generated with those parts at once
    at_once = generate_tree(tmp_path / "at_once", {**config.synthetic, "workers": 1},
                            parts=["K01", "K02", "K01-colour"], log=quiet)
    assert _digest(at_once) == grown
    # re-planned, the default build is up to date: the new files are not among its inputs
    plan = make_build(None, out=out, overrides=TINY, log=quiet).make_plan()
    states = {(s, item.state) for s, items in plan.items() for item in items}
    assert states and {state for _, state in states} == {"up-to-date"}, states


@pytest.mark.slow
def test_bvh_joints_project_onto_the_rendered_body(tree):
    """At least 95 % of unoccluded joints land on the body in the K01 depth image (as the Kinect
    measures it: within the body's radius plus 3σ of the simulated depth noise and half a
    quantisation step)."""
    from mhad_ext.synth.error_model import kinect_depth

    sensor = kinect_depth()
    layout = discover(tree)
    rw, intr = layout.calibration("K01")
    Rw, Tw = read_extrinsics(rw)
    cal = read_intrinsics(intr)
    cam = Camera(K=cal.K, dist=cal.dist, R_world_to_cam=Rw, t_world_to_cam_mm=Tw)
    radius = joint_radius_mm()
    on_body = tested = 0
    for key in layout.sequences:
        motion = read_bvh(layout.bvh(key))
        joints = forward_kinematics(motion.skeleton, motion.frames, scale_to_mm=10.0)
        corr = read_correspondences(layout.correspondences(key, "K01"))
        for f, path in list(enumerate(layout.depth_frames(key, "K01")))[::5]:
            depth = read_pgm(path).astype(float)
            uv, z = cam.project(joints[corr.mocap_frame[f]])
            px = np.rint(uv).astype(int)
            inside = (px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 480)
            d = np.zeros(len(z))
            d[inside] = depth[px[inside, 1], px[inside, 0]]
            unoccluded = inside & (d > 0) & (d > z - radius - 40.0)
            z2_fb = z ** 2 / sensor.focal_baseline_px_mm    # mm of depth per px of disparity
            noise_mm = 3 * sensor.disparity_noise_px * z2_fb + sensor.disparity_step_px * z2_fb / 2
            tested += unoccluded.sum()
            on_body += (unoccluded & (np.abs(d - z) <= radius + 30.0 + noise_mm)).sum()
    assert tested > 500
    assert on_body / tested >= 0.95, on_body / tested


@pytest.mark.slow
def test_generation_is_deterministic_and_never_overwrites(tmp_path):
    """Every file of the tree, synthetic.json and SYNTHETIC.md included, is byte-identical between
    two generations with the same parameters, whatever the worker count and the BLAS/OpenMP
    thread count (checked here on one machine).

    Across CPUs only some files are guaranteed: calibration, correspondences and K01 time
    stamps are integers or written from constants, and synthetic.json / SYNTHETIC.md hold no
    timing or worker count. The others are computed in floating point before they are rounded
    to their fixed text precision (BVH 6 decimals, markers 4 decimals, K02 stamps 6 decimals,
    OpenPose JSON 6 significant digits) or to integer depth (mm) and colour: numpy's SIMD
    sin/cos and Open3D's ray caster may differ by an ulp between CPU feature sets, which flips
    a value only where it lies within that ulp of a rounding boundary. Builds on such a tree
    are judged by `compare_manifests` within its stated tolerance.
    """
    params = {"subjects": 1, "actions": 2, "seconds": 0.5, "seed": 3}
    a = generate_tree(tmp_path / "a", {**params, "workers": 1}, log=lambda *x: None)
    code = ("import sys; from pathlib import Path; from mhad_ext.synth.tree import generate_tree; "
            f"generate_tree(Path(sys.argv[1]), {{**{params!r}, 'workers': 2}}, log=print)")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "b")], check=True, env=env,
                   capture_output=True)
    b = tmp_path / "b"

    def digest(root):
        return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}

    da, db = digest(a), digest(b)
    assert da == db and len(da) > 40 and "synthetic.json" in da and "SYNTHETIC.md" in da
    # a front-only tree holds the same K01 files (the calibration fit builds on such trees)
    c = generate_tree(tmp_path / "c", {**params, "kinects": ["K01"], "workers": 1},
                      log=lambda *x: None)
    dc = digest(c)
    k01 = {k: v for k, v in da.items() if ("kin01" in k.lower() or "Kin01" in k or "k01" in k)}
    assert len(k01) > 20 and all(dc[k] == v for k, v in k01.items())
    assert not any("kin02" in k.lower() or "k02_" in k for k in dc if not k.startswith("Calibration"))
    with pytest.raises(ConfigError, match="not empty"):
        generate_tree(tmp_path / "a", params)
    with pytest.raises(ConfigError, match="unknown synthetic parameter"):
        synthetic_tree_path({"subject": 2})


def test_which_parts_a_pipeline_reads():
    """The estimate stage's Kinect, and its colour where the stage reads colour frames (the
    MediaPipe source; a user's OpenPose binary run on them); a pipeline without estimate reads
    only the base's mocap; a part no tree holds is refused, naming the parts there are."""
    assert parts_read_by(load_pipeline().params["estimate"]) == ("K01",)
    assert parts_read_by(load_pipeline(REAR).params["estimate"]) == ("K02",)
    assert parts_read_by({"kinect": "k2", "source": "openpose", "openpose_bin": "/opt/op"}) == (
        "K02", "K02-colour")
    assert parts_read_by(None) == ()
    with pytest.raises(ConfigError, match="K01, K02, K01-colour, K02-colour"):
        ensure_synthetic_tree({}, ["K01-depth"])
    with pytest.raises(ConfigError, match="holds: K01, K01-colour"):
        generate_tree(Path("never-written"), {"kinects": ["K01"]}, parts=["K02"])
    assert not Path("never-written").exists()
