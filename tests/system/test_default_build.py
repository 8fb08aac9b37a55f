"""The default build (`make mhad-extended` without MHAD_ROOT) reproduces the committed manifest."""
from __future__ import annotations

import json

import pytest
from helpers import REPO

from mhad_ext.cli import main
from mhad_ext.core.skeletons import MHAD_BVH
from mhad_ext.pipeline.config import load_pipeline
from mhad_ext.shards.dataset import open_dataset
from mhad_ext.shards.manifest import compare_manifests
from mhad_ext.synth.tree import synthetic_params, take_lengths_s

pytestmark = pytest.mark.slow


def test_default_build_matches_committed_manifest(default_build, capsys):
    config = load_pipeline()
    result, _ = default_build
    version_dir = result.version_dir
    assert version_dir.parts[-2:] == (config.dataset, config.version)
    built = json.loads((version_dir / "manifest.json").read_text())
    committed = REPO / "manifests" / f"{config.dataset}-{config.version}.json"
    expected = json.loads(committed.read_text())
    # Bit for bit only where the recorded environment (CPU model and flags, BLAS kernels,
    # library versions) equals the committed manifest's, as on the machine that made it;
    # elsewhere within the stated tolerance (tests/shards/test_manifest.py proves both modes).
    same_machine = built["environment"] == expected["environment"]
    assert compare_manifests(built, expected) == []
    assert compare_manifests(built, expected, exact=False) == []
    if same_machine:
        assert compare_manifests(built, expected, exact=True) == []
    # the comparison is not vacuous: a changed parameter or array would be caught
    assert sum(len(i["sequences"]) for i in expected["stages"].values()) >= 6
    tampered = json.loads(json.dumps(expected))
    row = next(iter(tampered["stages"]["mocap"]["sequences"].values()))
    row["content_hash"] = "0" * 64
    row["stats"]["positions"]["mean"] += 1.0
    assert compare_manifests(built, tampered, exact=True)
    assert compare_manifests(built, tampered, exact=False)
    assert open_dataset(version_dir).stage == config.final_stage == "evaluate"
    ds = open_dataset(version_dir, stage="mocap")
    seq = ds["S01_A02_R01"]
    assert seq.joint_names == MHAD_BVH.joint_names and seq.units == "mm" and seq.fps == 480.0
    seconds = take_lengths_s(synthetic_params(config.synthetic), 6)[1]   # 5–30 s, like MHAD's
    assert seq.positions.shape == (round(seconds * 480), 35, 3) and seq.mask.all()
    # feet on the floor, head up: the world frame is Y up in mm
    assert -30 < seq.positions[:, MHAD_BVH.index("LeftToeBase_Site"), 1].min() < 60
    assert 1400 < seq.positions[:, MHAD_BVH.index("Head_Site"), 1].mean() < 2000
    capsys.readouterr()
    assert main(["info", str(version_dir)]) == 0
    text = capsys.readouterr().out
    assert f"mhad_extended {config.version}" in text and "6 sequences" in text
    assert "LWrist<-LElbow" in text and "mm" in text
    assert main(["validate", str(version_dir.parent.parent)]) == 0
    # the committed DATASET_CARD.md is the card of this build (`make card` regenerates it)
    from mhad_ext.outputs.card import render_card

    card = render_card(version_dir)
    for section in ("## Dataset summary", "## Dataset structure", "## How each stage",
                    "as the paper's Table 1", "## Known issues", "## Versioning",
                    "## Integrity", "## Licences and citation"):
        assert section in card
    # every figure is on input registered and debiased with the same sequence's mocap
    assert "`register` fitted each sequence rigidly to its own mocap" in card.split(
        "## Known issues")[1]
    if same_machine:
        assert (REPO / "DATASET_CARD.md").read_text() == card


MACHINE_UNITS = {"mm", "ms", "s", "1", "bool"}


def test_every_array_unit_is_machine_readable(default_build):
    """Each dataset's ``units`` attribute, read with plain h5py, is a unit string a program can
    parse (issue 24); what used to be said in it in words is the ``description`` attribute."""
    import h5py

    version_dir = default_build[0].version_dir
    seen, described = set(), {}
    for shard in sorted(version_dir.glob("*/*.h5")):
        with h5py.File(shard, "r") as f:
            for group in f.values():
                for name, d in group.items():
                    unit = d.attrs["units"]
                    seen.add(unit.decode() if isinstance(unit, bytes) else unit)
                    if "description" in d.attrs:
                        described[name] = d.attrs["description"]
    assert seen <= MACHINE_UNITS, sorted(seen - MACHINE_UNITS)
    assert "NaN: joint never valid" in described["bias_offsets_mm"]
    assert described["R"] == "rotation, D-Mocap world → mocap world"
    assert described["mocap_frame"] == "index of the 480 Hz mocap frame at this Kinect frame"
    assert described["chosen_person"] == "index of the tracked person in each frame's list"


NUMBER = r"\d+(?:,\d{3})*(?:\.\d+)?"


def test_every_figure_of_the_committed_card_is_that_of_a_default_build(default_build):
    """DATASET_CARD.md is `mhad_ext card` of the default build (`make card`) on every machine,
    not only on the one that made it: the same text, and each figure within one unit of its last
    printed digit of the card this build gives (other CPUs round float32 sums differently), so a
    figure typed into the card, or a build whose error changed, fails here. The committed card
    was made with PyTorch installed; without it the methods that need a model are skipped for
    that reason too, which is the one difference allowed."""
    import re

    from mhad_ext.methods import TORCH_INSTALL, torch_import_error
    from mhad_ext.outputs.card import render_card

    committed = (REPO / "DATASET_CARD.md").read_text()
    card = render_card(default_build[0].version_dir)
    if torch_import_error() is not None:
        card = card.replace(f"needs PyTorch: {TORCH_INSTALL}, then ", "")
    assert re.sub(NUMBER, "#", committed) == re.sub(NUMBER, "#", card)
    pairs = list(zip(re.findall(NUMBER, committed), re.findall(NUMBER, card)))
    off = [(a, b) for a, b in pairs if a != b and abs(
        float(a.replace(",", "")) - float(b.replace(",", ""))) > 1.01 * 10.0 ** -len(
            (a.split(".") + [""])[1])]
    assert len(pairs) > 100 and not off, off
