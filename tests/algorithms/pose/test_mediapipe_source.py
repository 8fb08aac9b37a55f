"""MediaPipe Pose as a BODY_25 source (mhad_ext.algorithms.pose.mediapipe_source).

The mapping and the missing-package error are tested everywhere; the detector tests skip when
mediapipe (the optional ``pose`` extra) or the real sample frames are absent.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED_DATA

from mhad_ext.algorithms.pose.mediapipe_source import (
    MEDIAPIPE_TO_BODY25,
    landmarks_to_body25,
    require_mediapipe,
)
from mhad_ext.core.errors import ConfigError
from mhad_ext.core.skeletons import BODY_25


def _mediapipe():
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        pytest.skip('mediapipe is not installed (optional: pip install "mhad-ext[pose]")')


def _shared(*parts) -> Path:
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real sample data not available at {p} (only on development machines)")
    return p


def assert_plausible_body25(kp: np.ndarray, width: int, height: int, full_body: bool = True):
    """One upright person: nose above neck above mid-hip, shoulders and hips either side.

    The hips must be confidently detected inside the image only when ``full_body``.
    """
    j = {name: kp[BODY_25.index(name)] for name in BODY_25.joint_names}
    required = ("Nose", "Neck", "RShoulder", "LShoulder") + (("MidHip", "RHip", "LHip") if full_body else ())
    for name in required:
        assert j[name][2] > 0.5, f"{name} not confidently detected: {j[name]}"
        assert 0 <= j[name][0] < width and 0 <= j[name][1] < height, f"{name} off the image"
    assert j["Nose"][1] < j["Neck"][1] < j["MidHip"][1]
    assert (j["RShoulder"][0] - j["Neck"][0]) * (j["LShoulder"][0] - j["Neck"][0]) < 0
    assert (j["RHip"][0] - j["MidHip"][0]) * (j["LHip"][0] - j["MidHip"][0]) < 0
    np.testing.assert_allclose(j["Neck"][:2], (j["RShoulder"][:2] + j["LShoulder"][:2]) / 2)
    shoulder_px = np.linalg.norm(j["RShoulder"][:2] - j["LShoulder"][:2])
    torso_px = np.linalg.norm(j["Neck"][:2] - j["MidHip"][:2])
    assert 0.3 < shoulder_px / torso_px < 1.5
    assert np.isnan(kp[[20, 23], :2]).all() and (kp[[20, 23], 2] == 0).all()  # no small toes


# ------------------------------------------------------------------------ always (no mediapipe)

def test_mapping_of_landmarks():
    rng = np.random.default_rng(0)
    lm = np.column_stack([rng.uniform(0, 1, 33), rng.uniform(0, 1, 33), rng.uniform(0.1, 1, 33)])
    kp = landmarks_to_body25(lm, width=640, height=480)
    px = np.column_stack([lm[:, 0] * 640 - 0.5, lm[:, 1] * 480 - 0.5, lm[:, 2]])
    pairs = {"Nose": 0, "RShoulder": 12, "RElbow": 14, "RWrist": 16, "LShoulder": 11,
             "LElbow": 13, "LWrist": 15, "RHip": 24, "RKnee": 26, "RAnkle": 28, "LHip": 23,
             "LKnee": 25, "LAnkle": 27, "REye": 5, "LEye": 2, "REar": 8, "LEar": 7,
             "LBigToe": 31, "LHeel": 29, "RBigToe": 32, "RHeel": 30}
    for name, i in pairs.items():
        np.testing.assert_allclose(kp[BODY_25.index(name)], px[i], err_msg=name)
    np.testing.assert_allclose(kp[1], [*(px[11, :2] + px[12, :2]) / 2, min(lm[11, 2], lm[12, 2])])
    np.testing.assert_allclose(kp[8], [*(px[23, :2] + px[24, :2]) / 2, min(lm[23, 2], lm[24, 2])])
    assert np.isnan(kp[[20, 23], :2]).all() and (kp[[20, 23], 2] == 0).all()
    assert sorted(MEDIAPIPE_TO_BODY25[MEDIAPIPE_TO_BODY25 >= 0]) == sorted(pairs.values())
    lm[13, 2] = 0.0  # visibility 0 -> missing (LElbow)
    assert np.isnan(landmarks_to_body25(lm, 640, 480)[6, :2]).all()
    with pytest.raises(ValueError, match="33"):
        landmarks_to_body25(lm[:25], 640, 480)


def test_missing_mediapipe_tells_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # makes `import mediapipe` fail
    with pytest.raises(ConfigError) as err:
        require_mediapipe()
    assert 'pip install "mhad-ext[pose]"' in str(err.value) and "mediapipe==0.10.14" in str(err.value)


# --------------------------------------------------------------------------- with mediapipe

@pytest.mark.slow
def test_astronaut_gives_one_plausible_person():
    _mediapipe()
    skimage_data = pytest.importorskip("skimage.data", reason="scikit-image is not installed")
    from mhad_ext.algorithms.pose.mediapipe_source import MediaPipeBody25
    image = skimage_data.astronaut()
    with MediaPipeBody25(static_image_mode=True) as detector:
        kp = detector.detect(image)
        again = detector.detect(image)
    assert kp is not None and kp.shape == (25, 3)
    assert_plausible_body25(kp, image.shape[1], image.shape[0], full_body=False)  # a bust
    # facing the camera: her right shoulder is on the image's left
    assert kp[2, 0] < kp[1, 0] < kp[5, 0]
    np.testing.assert_allclose(again, kp, atol=1.0)  # static mode: the same image, the same pose
    with MediaPipeBody25(static_image_mode=True) as detector:
        assert detector.detect(np.zeros((240, 320, 3), np.uint8)) is None  # nobody in a black image


def test_person_video_frames():
    _mediapipe()
    cv2 = pytest.importorskip("cv2")
    from mhad_ext.algorithms.pose.mediapipe_source import detect_sequence
    from mhad_ext.algorithms.pose.track import track_subject
    cap = cv2.VideoCapture(str(_shared("video", "cam01.mp4")))
    frames = []
    while len(frames) < 5:
        ok, bgr = cap.read()
        assert ok, "could not read 5 frames of cam01.mp4"
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    cap.release()
    people = detect_sequence(frames)
    assert [len(p) for p in people] == [1] * 5
    height, width = frames[0].shape[:2]
    for p in people:
        assert_plausible_body25(p[0], width, height)
    res = track_subject(people)
    assert (res.chosen == 0).all() and (res.reason[1:] == "tracked").all()
    assert (res.score[1:] < 0.1).all()  # consecutive frames at 60 fps barely move


def test_five_people_kinect_frame_lifts_to_a_plausible_body():
    _mediapipe()
    cv2 = pytest.importorskip("cv2")
    from mhad_ext.algorithms.camera import Camera
    from mhad_ext.algorithms.pose.lift import lift_sequence
    from mhad_ext.algorithms.pose.mediapipe_source import MediaPipeBody25
    folder = _shared("rgbd", "pcl_five_people")
    rgb = cv2.cvtColor(cv2.imread(str(folder / "five_people_color.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(folder / "five_people_depth_mm.png"), cv2.IMREAD_ANYDEPTH)
    with MediaPipeBody25(static_image_mode=True) as detector:
        kp = detector.detect(rgb)
    assert kp is not None
    assert_plausible_body25(kp, 640, 480)
    camera = Camera(K=[[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]], dist=np.zeros(4),
                    R_world_to_cam=np.eye(3), t_world_to_cam_mm=np.zeros(3))
    res = lift_sequence(kp[None], depth[None], camera, "robust", max_depth_mm=8000)
    X = res.X_world_mm[0]
    assert res.mask[0, [1, 2, 5, 8, 9, 12]].all()
    shoulder_mm = np.linalg.norm(X[2] - X[5])
    torso_mm = np.linalg.norm(X[1] - X[8])
    assert 250 < shoulder_mm < 500 and 350 < torso_mm < 700
    assert 1000 < np.median(res.depth_mm[0, [1, 2, 5, 8]]) < 6000
