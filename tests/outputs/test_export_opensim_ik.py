"""An OpenSim-ready trial (issue 24): OpenSim's InverseKinematicsTool on exported D-Mocap and
mocap, with the BODY_25 marker model Pose2Sim ships, set up as Pose2Sim's kinematics step does
(Model_Pose2Sim_simple.osim + Markers_Body25.xml + IK_Setup_Pose2Sim_Body25.xml).

The motion is typed in here, not made by our code: a standing subject (mm, Y up, facing +X as
OpenSim models do, left at -Z) walking forward at 1 m/s while bending the right knee from 0 to
50 degrees and back. IK must find that knee angle in both skeletons. Runs only where OpenSim and
Pose2Sim are installed (``pip install "mhad-ext[opensim]"`` and ``pip install --no-deps
pose2sim``), in a subprocess (see opensim_tools).
"""
from __future__ import annotations

import importlib.util
import json

import numpy as np
import pandas as pd
import pytest
from helpers import make_seq, write_dataset
from opensim_tools import run_opensim

from mhad_ext.cli import main
from mhad_ext.core.skeletons import MHAD16

STAND_MM = {"MidHip": (0, 950, 0), "LHip": (0, 930, -90), "RHip": (0, 930, 90),
            "LKnee": (0, 500, -90), "RKnee": (0, 500, 90), "LAnkle": (-10, 80, -90),
            "RAnkle": (-10, 80, 90), "LToe": (150, 20, -110), "RToe": (150, 20, 110),
            "Neck": (0, 1430, 0), "LShoulder": (0, 1400, -180), "RShoulder": (0, 1400, 180),
            "LElbow": (0, 1110, -200), "RElbow": (0, 1110, 200), "LWrist": (20, 850, -210),
            "RWrist": (20, 850, 210)}
FRAMES, FPS, KNEE_MAX_DEG = 30, 30.0, 50.0

pytestmark = pytest.mark.slow          # OpenSim's inverse kinematics in subprocesses

IK = """
import json, sys
import xml.etree.ElementTree as ET
from pathlib import Path
import opensim as osim
import Pose2Sim

setup = Path(Pose2Sim.__file__).parent / "OpenSim_Setup"
out, runs = Path(sys.argv[1]), json.loads(sys.argv[2])    # [name, TRC, marker name prefix]
osim.Logger.setLevelString("warn")
osim.ModelVisualizer.addDirToGeometrySearchPaths(str(setup / "Geometry"))
models = {}
for name, trc, prefix in runs:
    if prefix not in models:
        # the model with Pose2Sim's BODY_25 markers (named with the prefix, for a combined file)
        markers = ET.parse(setup / "Markers_Body25.xml")
        for m in markers.getroot().iter("Marker"):
            m.set("name", prefix + m.get("name"))
        models[prefix] = out / f"model{len(models)}.osim"
        markers.write(models[prefix].with_suffix(".xml"))
        model = osim.Model(str(setup / "Model_Pose2Sim_simple.osim"))
        model.set_MarkerSet(osim.MarkerSet(str(models[prefix].with_suffix(".xml"))))
        model.initSystem()
        model.printToXML(str(models[prefix]))
    table = osim.TimeSeriesTableVec3(trc)
    times = list(table.getIndependentColumn())
    tree = ET.parse(setup / "IK_Setup_Pose2Sim_Body25.xml")
    root = tree.getroot()
    for task in root.iter("IKMarkerTask"):
        task.set("name", prefix + task.get("name"))
    root.find("InverseKinematicsTool").set("name", name)
    root.find(".//model_file").text = str(models[prefix])
    root.find(".//marker_file").text = str(Path(trc).resolve())
    root.find(".//time_range").text = f"{times[0]} {times[-1]}"
    root.find(".//output_motion_file").text = str(out / f"{name}.mot")
    root.find(".//results_directory").text = str(out)
    root.find(".//report_marker_locations").text = "true"
    tree.write(out / f"{name}_setup.xml")
    osim.InverseKinematicsTool(str(out / f"{name}_setup.xml")).run()
print(json.dumps({"ok": True}))
"""


def knee_motion_mm(t):
    """(T, 16, 3) MHAD16 positions: STAND_MM moving +X at 1 m/s, the right shank swinging back
    about the knee's lateral (Z) axis by ``KNEE_MAX_DEG · sin²(π t / t_end)``."""
    theta = np.deg2rad(KNEE_MAX_DEG) * np.sin(np.pi * t / t[-1]) ** 2
    x = np.array([STAND_MM[j] for j in MHAD16.joint_names], float)[None].repeat(len(t), 0)
    knee = MHAD16.index("RKnee")
    c, s = np.cos(theta), np.sin(theta)
    for j in (MHAD16.index("RAnkle"), MHAD16.index("RToe")):
        d = x[:, j] - x[:, knee]
        x[:, j, 0] = x[:, knee, 0] + c * d[:, 0] + s * d[:, 1]
        x[:, j, 1] = x[:, knee, 1] - s * d[:, 0] + c * d[:, 1]
    x[..., 0] += 1000.0 * t[:, None]
    return x, np.rad2deg(theta)


def read_sto(path):
    lines = open(path).read().split("\n")
    start = next(i for i, line in enumerate(lines) if line.strip() == "endheader") + 1
    df = pd.read_csv(path, sep="\t", skiprows=start)
    df.columns = [c.strip() for c in df.columns]
    return df


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    if importlib.util.find_spec("Pose2Sim") is None:
        pytest.skip("Pose2Sim is not installed (pip install --no-deps pose2sim)")
    root = tmp_path_factory.mktemp("ik")
    t = np.arange(FRAMES) / FPS
    mocap, theta_deg = knee_motion_mm(t)
    noise = np.random.default_rng(0).normal(0, 5.0, mocap.shape)     # D-Mocap: mocap + 5 mm
    seq = make_seq("S01_A01_R01", frames=FRAMES)
    seq.arrays.update({"time_s": 823.02 + t, "positions": (mocap + noise).astype(np.float32),
                       "mask": np.ones((FRAMES, 16), bool),
                       "reference": mocap.astype(np.float32),
                       "reference_mask": np.ones((FRAMES, 16), bool)})
    ds = write_dataset(root / "v", [seq])
    runs = []
    for names in ("body25", "mhad"):
        out = root / names
        assert main(["export", str(ds), "--format", "trc", "--field", "positions,reference",
                     "--units", "m", "--marker-names", names, "--out", str(out)]) == 0
        runs += [(f"{names}_{f}", str(out / f / "S01_A01_R01.trc"), "")
                 for f in ("positions", "reference")]
    both = root / "combined"
    assert main(["export", str(ds), "--format", "trc", "--field", "positions,reference",
                 "--units", "m", "--marker-names", "body25", "--combine", "--out",
                 str(both)]) == 0
    runs += [(f"combined_{f}", str(both / "positions+reference" / "S01_A01_R01.trc"), f"{f}:")
             for f in ("positions", "reference")]
    results = root / "ik"
    results.mkdir()
    run_opensim(IK, results, json.dumps(runs))
    return results, theta_deg


def markers_in_use(results, name):
    cols = read_sto(results / f"{name}_ik_model_marker_locations.sto").columns
    return {c[:-3] for c in cols if c.endswith("_tx")}


@pytest.mark.parametrize("field", ["positions", "reference"])
def test_ik_uses_all_16_markers_and_finds_the_knee_angle(trial, field):
    results, theta_deg = trial
    used = markers_in_use(results, f"body25_{field}")
    assert len(used) == 16 and {"CHip", "LBigToe", "RBigToe"} <= used
    mot = read_sto(results / f"body25_{field}.mot")
    assert len(mot) == FRAMES
    knee = mot["knee_angle_r"].to_numpy()
    assert np.corrcoef(knee, theta_deg)[0, 1] > 0.95
    assert abs(np.ptp(knee) - KNEE_MAX_DEG) < 10           # degrees of flexion, as typed in
    assert np.ptp(mot["knee_angle_l"]) < 10                 # the left knee stays still
    np.testing.assert_allclose(mot["time"], np.arange(FRAMES) / FPS, atol=1e-6)
    assert np.isfinite(mot.drop(columns="time").to_numpy()).all()


def test_our_own_names_lose_three_markers_in_ik(trial):
    """Why --marker-names body25: with our joint names OpenSim ignores MidHip, LToe and RToe
    without a word (13 of 16 used)."""
    results, _ = trial
    used = markers_in_use(results, "mhad_reference")
    assert len(used) == 13 and not used & {"MidHip", "LToe", "RToe", "CHip"}


@pytest.mark.parametrize("field", ["positions", "reference"])
def test_one_combined_file_gives_each_skeletons_angles(trial, field):
    """IK on the file holding both skeletons, with the model's markers named with one prefix,
    uses that skeleton's 16 markers and gives the angles of its own file."""
    results, _ = trial
    used = markers_in_use(results, f"combined_{field}")
    assert used == {f"{field}:{n}" for n in markers_in_use(results, f"body25_{field}")}
    alone = read_sto(results / f"body25_{field}.mot")
    combined = read_sto(results / f"combined_{field}.mot")
    for angle in ("knee_angle_r", "hip_flexion_r", "knee_angle_l", "pelvis_tx"):
        np.testing.assert_allclose(combined[angle], alone[angle], rtol=0, atol=1e-3)
