"""Import of the authors' published extended MHAD (docs/formats.md §3) and its figures.

The first half writes tiny releases in the release's layout with scipy/numpy; the second half
uses the real two-subject sample under ../shared/data (skipped when absent) and checks the
release's relations and figures independently from the raw files.
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io as sio
from helpers import REPO, shared_data, with_phantom, write_release

import mhad_ext
from mhad_ext.cli import main
from mhad_ext.core.errors import InputError
from mhad_ext.core.skeletons import MHAD16
from mhad_ext.evaluation.compare import compare
from mhad_ext.io.published import (
    REAR_SET_NOTE,
    discover_published,
    read_mat_positions,
    read_npz_positions,
)
from mhad_ext.shards.manifest import Manifest
from mhad_ext.shards.store import content_hash, file_sha256, validate_shard
from mhad_ext.stages.importer import import_published, run

FRONT = "mhad_d_mocap_published_front"
REAR = "mhad_d_mocap_published_rear"


# ------------------------------------------------------------------ a tiny release, written here

@pytest.fixture
def release(tmp_path):
    root = tmp_path / "MHAD-D-Mocap"
    return root, write_release(root)


def test_front_import_stores_the_autoencoder_frame_in_xyz(release, tmp_path):
    root, truth = release
    out = tmp_path / "out"
    summary = import_published(root, out, "front")
    assert (summary.imported, summary.skipped, summary.failed) == (3, 0, 0) and summary.ok
    vdir = out / FRONT / "1.0.0"
    assert Path(summary) == vdir
    ds = mhad_ext.open_dataset(summary)
    assert ds.ids == sorted(truth) and ds.name == FRONT and ds.stage == "published"
    for seq_id, t in truth.items():
        kin_ae, mocap_ae, mocap_world, floor, extra = t["front"]
        seq = ds[seq_id]
        np.testing.assert_array_equal(seq.positions, kin_ae.astype(np.float32))
        np.testing.assert_array_equal(seq.arrays["reference"], mocap_ae.astype(np.float32))
        np.testing.assert_array_equal(seq.arrays["mocap_world"], mocap_world.astype(np.float32))
        assert seq.mask.all() and seq.arrays["reference_mask"].all()
        np.testing.assert_array_equal(seq.time_s, np.arange(len(kin_ae)) / 30.0)
        assert seq.fps == 30.0 and seq.units == "mm" and seq.reference == "reference"
        assert seq.joint_names == MHAD16.joint_names and seq.parents == MHAD16.parents
        assert "NOT the MHAD world frame" in seq.axes
        a = seq.attrs
        assert a["release_commit"] == "708ece7" and a["kinect"] == "K01"
        assert a["mocap_trimmed_frames"] == extra and a["mocap_file_frames"] == len(kin_ae) + extra
        assert a["floor_offset_mm"] == pytest.approx(floor)
        assert a["subject"] == int(seq_id[1:3]) and a["repetition"] == int(seq_id[-2:])
        assert "(z, x, y)" in a["conventions"]["axis_permutation"]
        assert f"K1_kinect_{seq_id}.mat" in seq.source
    man = Manifest.load(vdir)
    assert man.final_stage == "published"
    assert "708ece7" in man.data["release_notes"]["1.0.0"]
    for seq_id, row in man.rows("published").items():
        shard = vdir / row["shard"]
        assert row["status"] == "ok" and row["sha256"] == file_sha256(shard)
        assert row["size"] == shard.stat().st_size and validate_shard(shard, row["sha256"]) == []
        seq = ds[seq_id]
        assert row["content_hash"] == content_hash(seq.arrays)
        assert row["n_frames"] == len(truth[seq_id]["front"][0])
        assert row["meta"] == {"subject": seq.subject, "action": seq.action,
                               "repetition": seq.repetition, "kinect": "K01"}
        assert row["stats"]["positions"]["mean"] == pytest.approx(
            float(truth[seq_id]["front"][0].mean()), abs=1e-3)


def test_rear_import_stays_in_the_world_frame(release, tmp_path):
    root, truth = release
    ds = mhad_ext.open_dataset(import_published(root, tmp_path / "out", "rear"))
    assert ds.name == REAR and len(ds) == 3
    for seq_id, t in truth.items():
        rear_kin, rear_mocap = t["rear"]
        seq = ds[seq_id]
        np.testing.assert_array_equal(seq.positions, rear_kin.astype(np.float32))
        np.testing.assert_array_equal(seq.arrays["reference"], rear_mocap.astype(np.float32))
        assert seq.axes.startswith("MHAD world") and seq.attrs["kinect"] == "K02"
        assert "mocap_world" not in seq.arrays


@pytest.mark.slow
def test_rear_import_says_how_far_the_rear_set_is_from_its_mocap(release, tmp_path, capsys):
    """The rear set's known error is stated where its user sees it: the import summary, the
    evaluation report and the dataset card (not for the front set)."""
    from mhad_ext.evaluation import evaluate_dataset
    from mhad_ext.outputs.card import render_card

    assert "389 mm" in REAR_SET_NOTE and "±15 frames" in REAR_SET_NOTE
    root, _ = release
    out = tmp_path / "out"
    assert run(argparse.Namespace(root=str(root), out=str(out), facing="both", only=None)) == 0
    printed = capsys.readouterr().out
    front_part, rear_part = printed.split(f"{REAR} 1.0.0 (rear)")
    assert f"  note: {REAR_SET_NOTE}" in rear_part and "note:" not in front_part
    rear_dir, front_dir = out / REAR / "1.0.0", out / FRONT / "1.0.0"
    for vdir, says in ((rear_dir, True), (front_dir, False)):
        r = evaluate_dataset(vdir, methods=("raw", "kf"), out_dir=tmp_path / vdir.parent.name,
                             log=lambda *a: None)
        md = (r["out_dir"] / "report.md").read_text()
        assert (REAR_SET_NOTE in md.split("## Table 1")[0]) is says
        card = render_card(vdir)
        assert (f"**The authors' rear set.** {REAR_SET_NOTE}" in card) is says
        assert ("- The authors' rear set is far from its own mocap" in card) is says


@pytest.mark.slow
def test_an_evaluation_of_the_front_set_says_its_defaults_were_chosen_on_it(release, tmp_path):
    """The library defaults were chosen on the published S01 and S02: a plain evaluate says so
    before its tables; an evaluation of other data does not."""
    from helpers import noisy_dataset

    from mhad_ext.cli import main
    from mhad_ext.evaluation.report import CHOSEN_ON_RELEASE_NOTE

    root, _ = release
    front = Path(import_published(root, tmp_path / "out", "front"))
    assert main(["evaluate", str(front), "--methods", "raw,kf", "--out",
                 str(tmp_path / "plain")]) == 0
    head = (tmp_path / "plain" / "report.md").read_text().split("## Table 1")[0]
    assert CHOSEN_ON_RELEASE_NOTE in head and "S01 and S02" in CHOSEN_ON_RELEASE_NOTE
    assert "prepared with its own reference" in head and "same sequence's mocap" in head
    other = noisy_dataset(tmp_path / "v", n=2, sigma=10.0)
    assert main(["evaluate", str(other), "--methods", "raw,kf", "--out",
                 str(tmp_path / "other")]) == 0
    other_md = (tmp_path / "other" / "report.md").read_text()
    assert "Not held out" not in other_md and "prepared with its own reference" not in other_md


def test_the_card_names_each_average_and_says_the_input_was_prepared_with_its_mocap(release,
                                                                                     tmp_path):
    import re

    from helpers import noisy_dataset

    from mhad_ext.outputs.card import render_card

    # joints of unequal error, the worst one mostly missing: the two averages differ by ~8 mm
    uneven = noisy_dataset(tmp_path / "v", n=2, sigma=np.linspace(10, 200, 16)[:, None],
                           gaps=((15, 0, 250),))
    card = render_card(uneven)
    # the oracle: both averages from the shards, independently
    seqs = list(mhad_ext.open_dataset(uneven))
    err = np.concatenate([np.where(s.mask & s.reference_mask, np.linalg.norm(
        s.positions.astype(float) - s.reference_positions, axis=-1), np.nan) for s in seqs])
    section = card.split("## Error of the D-Mocap")[1].split("\n## ")[0]
    joint_mean = re.search(r"\(\*\*joint-mean\*\*\): \*\*([\d.]+) mm\*\*", section)
    pooled = re.search(r"\(\*\*pooled\*\*.*?: ([\d.]+) mm\.", section)
    assert float(joint_mean.group(1)) == pytest.approx(np.nanmean(np.nanmean(err, 0)), abs=0.05)
    assert float(pooled.group(1)) == pytest.approx(np.nanmean(err), abs=0.05)
    assert abs(np.nanmean(np.nanmean(err, 0)) - np.nanmean(err)) > 5
    assert "median" not in section.split("\n\n")[2].splitlines()[0]     # the table's header
    assert "prepared with its own reference" not in card                 # not said of this data
    root, _ = release
    known = render_card(import_published(root, tmp_path / "out", "front")).split(
        "## Known issues")[1]
    assert "**Scored on input prepared with its own reference.**" in known
    assert "registered to the mocap and debiased" in known


@pytest.mark.slow
def test_a_cross_subject_brace_on_the_front_set_marks_the_s02_fold_not_held_out(release,
                                                                                  tmp_path):
    """BRACE's settings were chosen on the published S02 (slow: trains a denoiser per fold)."""
    from mhad_ext.evaluation import evaluate_dataset

    pytest.importorskip("torch", reason="BRACE's denoiser needs PyTorch (mhad-ext[enhance])")
    root, _ = release
    front = Path(import_published(root, tmp_path / "out", "front"))
    r = evaluate_dataset(front, methods=("raw", "brace"), cross_subject=True,
                         out_dir=tmp_path / "cs", log=lambda *a: None)
    folds = {line.split("**")[1]: line for line in (r["out_dir"] / "report.md").read_text()
             .splitlines() if line.startswith("- BRACE for **")}
    assert "**Not held out**" in folds["S02"] and "Not held out" not in folds["S01"]


def test_reimport_skips_touches_nothing_else_and_redoes_only_a_changed_file(release, tmp_path):
    root, truth = release
    out = tmp_path / "out"
    import_published(root, out, "front", only="S01_*")
    vdir = out / FRONT / "1.0.0"
    (vdir / "my_notes.txt").write_text("keep me")
    first = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in (vdir / "published").iterdir()}
    s = import_published(root, out, "front")
    assert (s.imported, s.skipped, s.failed) == (1, 2, 0)
    for name, (mtime, data) in first.items():
        p = vdir / "published" / name
        assert p.stat().st_mtime_ns == mtime and p.read_bytes() == data
    assert (vdir / "my_notes.txt").read_text() == "keep me"
    # change one source file: only that sequence is imported again
    kin_ae = truth["S01_A02_R01"]["front"][0] + 1.0
    sio.savemat(root / "Front-Facing/D-Mocap/K1_kinect_S01_A02_R01.mat",
                {"frontKinect": kin_ae[..., [2, 0, 1]]})
    np.savez(root / "Front-Facing/dataForAutoencoder/D-Mocap/K1_S01_A02_R01_kinect.npz",
             data=with_phantom(kin_ae))
    s = import_published(root, out, "front")
    assert (s.imported, s.skipped, s.failed) == (1, 2, 0)
    np.testing.assert_array_equal(mhad_ext.open_dataset(vdir)["S01_A02_R01"].positions,
                                  kin_ae.astype(np.float32))
    # a shard written just before a kill (no manifest row) is adopted, not rewritten
    man = Manifest.load(vdir)
    del man.data["stages"]["published"]["sequences"]["S02_A01_R03"]
    man.save()
    s = import_published(root, out, "front")
    assert (s.imported, s.skipped) == (0, 3)
    assert Manifest.load(vdir).row("published", "S02_A01_R03")["status"] == "ok"


def test_the_import_is_a_build_of_the_published_pipelines(release, tmp_path, capsys):
    """`mhad_ext build --pipeline pipelines/published_*.toml --raw-root ROOT` is the import:
    the same shards (an import after it has nothing to do), with status, validate and the rear
    set's note in the build summary."""
    root, truth = release
    out = tmp_path / "out"
    for facing, dataset in (("front", FRONT), ("rear", REAR)):
        pipe = REPO / "pipelines" / f"published_{facing}.toml"
        assert main(["build", "--pipeline", str(pipe), "--raw-root", str(root), "--out",
                     str(out), "--no-progress"]) == 0
        text = capsys.readouterr().out
        assert "published: done 3, skipped 0 (up to date), failed 0" in text
        assert (REAR_SET_NOTE in text) is (facing == "rear")
        s = import_published(root, out, facing)
        assert (s.imported, s.skipped, s.failed) == (0, 3, 0) and Path(s) == out / dataset / "1.0.0"
        assert main(["status", "--pipeline", str(pipe), "--out", str(out)]) == 0
        assert "published: 3 sequences: 3 up-to-date" in capsys.readouterr().out
        assert main(["validate", str(out / dataset / "1.0.0")]) == 0
        assert "3 of 3 shard(s) valid" in capsys.readouterr().out
    ds = mhad_ext.open_dataset(out / FRONT / "1.0.0")
    np.testing.assert_array_equal(ds["S01_A02_R01"].positions,
                                  truth["S01_A02_R01"]["front"][0].astype(np.float32))
    man = Manifest.load(out / FRONT / "1.0.0")
    assert man.data["pipeline"]["file"] == "published_front.toml"
    assert man.data["stages"]["published"]["params"] == {"facing": "front"}


@pytest.mark.slow
def test_import_on_workers_writes_the_same_shards(release, tmp_path, capsys):
    root, _ = release
    serial = Path(import_published(root, tmp_path / "serial", "front"))
    assert main(["import-published", str(root), "--out", str(tmp_path / "dask"), "--facing",
                 "front", "--workers", "2"]) == 0
    assert "imported 3, skipped 0 (up to date), failed 0" in capsys.readouterr().out
    rows = {d: Manifest.load(d).rows("published") for d in (serial, tmp_path / "dask" / FRONT
                                                             / "1.0.0")}
    a, b = rows.values()
    assert {k: (r["fingerprint"], r["content_hash"]) for k, r in a.items()} == \
        {k: (r["fingerprint"], r["content_hash"]) for k, r in b.items()}
    assert main(["import-published", str(root), "--out", str(tmp_path / "dask"), "--facing",
                 "front", "--workers", "0"]) == 2
    assert "--workers must be a positive integer" in capsys.readouterr().err


def test_bad_files_fail_alone_naming_the_file(release, tmp_path, capsys):
    root, _ = release
    truncated = root / "Front-Facing/D-Mocap/K1_kinect_S01_A01_R01.mat"
    truncated.write_bytes(truncated.read_bytes()[:300])
    wrong = root / "Front-Facing/dataForAutoencoder/Mocap/K1_S01_A02_R01_mocap_anim.npz"
    np.savez(wrong, positions=np.zeros((15, 17, 3)))
    out = tmp_path / "out"
    s = import_published(root, out, "front")
    assert (s.imported, s.failed) == (1, 2) and not s.ok
    reasons = {sid: (path, reason) for sid, path, reason in s.failures}
    assert reasons["S01_A01_R01"][0] == str(truncated)
    assert "K1_kinect_S01_A01_R01.mat" in reasons["S01_A01_R01"][1]
    assert "'frontKinect'" in reasons["S01_A01_R01"][1] and "(T, 16, 3)" in reasons["S01_A01_R01"][1]
    assert reasons["S01_A02_R01"][0] == str(wrong)
    assert "expected key 'data'" in reasons["S01_A02_R01"][1]
    assert "found ['positions']" in reasons["S01_A02_R01"][1]
    assert "(T, 17, 3)" in reasons["S01_A02_R01"][1]
    rows = Manifest.load(out / FRONT / "1.0.0").rows("published")
    assert rows["S01_A01_R01"]["status"] == "failed"
    assert rows["S01_A01_R01"]["error_path"] == str(truncated)
    assert mhad_ext.open_dataset(out / FRONT / "1.0.0").ids == ["S02_A01_R03"]
    args = argparse.Namespace(root=str(root), out=str(out), facing="front", only=None)
    assert run(args) == 1
    assert "FAILED S01_A01_R01" in capsys.readouterr().out
    # the rear files are intact, so the rear import succeeds
    assert run(argparse.Namespace(root=str(root), out=str(out), facing="rear", only=None)) == 0


def test_wrong_mat_variable_and_shape_are_named(tmp_path):
    p = tmp_path / "K2_mocap_S01_A01_R01.mat"
    sio.savemat(p, {"frontMocap": np.zeros((5, 16, 3))})
    with pytest.raises(InputError) as e:
        read_mat_positions(p, "rearMocap")
    assert e.value.path == str(p)
    assert "expected variable 'rearMocap'" in str(e.value) and "found ['frontMocap']" in str(e.value)
    sio.savemat(p, {"rearMocap": np.zeros((5, 17, 3))})
    with pytest.raises(InputError, match=r"shape \(5, 17, 3\).*expected \(T, 16, 3\)"):
        read_mat_positions(p, "rearMocap")


def test_pickled_npz_is_refused(tmp_path):
    p = tmp_path / "K1_S01_A01_R01_kinect.npz"
    np.savez(p, data=np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError, match="never unpickled") as e:
        read_npz_positions(p)
    assert e.value.path == str(p)


def write_mat73(path: Path, name: str, array: np.ndarray) -> None:
    """A MATLAB v7.3 file: HDF5 with a 512-byte user block holding the MATLAB header; MATLAB
    stores column-major, so the dataset holds the array with its axes reversed."""
    with h5py.File(path, "w", userblock_size=512) as f:
        d = f.create_dataset(name, data=np.transpose(array))
        d.attrs["MATLAB_class"] = np.bytes_("double")
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Thu Jun 16 15:23:23 2022 HDF5 schema 1.00 ."
    header = text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM"
    with open(path, "r+b") as f:
        f.write(header)


def test_mat73_is_read_with_h5py(tmp_path):
    from scipy.io.matlab import matfile_version

    x = np.random.default_rng(1).normal(0, 100, (7, 16, 3))
    p = tmp_path / "K1_kinect_S01_A01_R01.mat"
    write_mat73(p, "frontKinect", x)
    assert matfile_version(str(p))[0] == 2
    with pytest.raises(NotImplementedError):
        sio.loadmat(p)                        # scipy cannot, so the h5py path is needed
    np.testing.assert_array_equal(read_mat_positions(p, "frontKinect"), x)
    with pytest.raises(InputError, match=r"expected variable 'rearKinect'.*found \['frontKinect'\]"):
        read_mat_positions(p, "rearKinect")


def test_inconsistent_release_files_fail_the_sequence(release, tmp_path):
    root, truth = release
    kin_ae = truth["S01_A01_R01"]["front"][0]
    np.savez(root / "Front-Facing/dataForAutoencoder/D-Mocap/K1_S01_A01_R01_kinect.npz",
             data=with_phantom(kin_ae + [0.0, 0.0, 5.0]))
    (root / "Front-Facing/dataForAutoencoder/Mocap/K1_S02_A01_R03_mocap_anim.npz").unlink()
    s = import_published(root, tmp_path / "out", "front")
    reasons = {sid: (path, reason) for sid, path, reason in s.failures}
    assert set(reasons) == {"S01_A01_R01", "S02_A01_R03"} and s.imported == 1
    assert reasons["S01_A01_R01"][0].endswith("K1_kinect_S01_A01_R01.mat")
    assert "by up to 5 mm" in reasons["S01_A01_R01"][1]
    assert reasons["S02_A01_R03"][0].endswith(
        "dataForAutoencoder/Mocap/K1_S02_A01_R03_mocap_anim.npz")
    assert "file missing" in reasons["S02_A01_R03"][1]


def test_discovery_ignores_case(release, tmp_path):
    root, _ = release
    for p in sorted(root.rglob("*"), key=lambda p: -len(p.parts)):
        p.rename(p.with_name(p.name.lower()))
    found = discover_published(root, "front")
    assert sorted(found) == ["S01_A01_R01", "S01_A02_R01", "S02_A01_R03"]
    assert found["S01_A02_R01"].files["mocap_mat"] == "front-facing/mocap/k1_mocap_s01_a02_r01.mat"
    # the Front Mocap variable keeps its original case; it is matched case-insensitively
    s = import_published(root, tmp_path / "out", "front")
    assert (s.imported, s.failed) == (3, 0)
    with pytest.raises(InputError, match="no rear-facing folder"):
        discover_published(root / "front-facing", "rear")


# ------------------------------------------------------------------ the real two-subject sample

PUBLISHED = {"mean_mm": 94.7, "median_mm": 37.0, "frac_over": 0.065,
             "joint_medians_mm": [9, 24, 26, 26, 36, 26, 28, 29, 39, 39, 35, 46, 63, 57, 73, 97]}


@pytest.fixture(scope="module")
def sample():
    return shared_data("mhad-d-mocap-dev")


@pytest.fixture(scope="module")
def imported(sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("published")
    front = import_published(sample, out, "front")
    rear = import_published(sample, out, "rear")
    assert front.ok and rear.ok and front.imported == rear.imported == 110
    return front.version_dir, rear.version_dir


def sample_ids(sample: Path) -> list[str]:
    return sorted(re.search(r"S\d\d_A\d\d_R\d\d", p.name).group(0)
                  for p in (sample / "Front-Facing/D-Mocap").glob("K1_kinect_*.mat"))


def raw_front(sample: Path, seq_id: str):
    fk = sio.loadmat(sample / f"Front-Facing/D-Mocap/K1_kinect_{seq_id}.mat")["frontKinect"]
    stem = f"K1_mocap_{seq_id}"
    fm = sio.loadmat(sample / f"Front-Facing/Mocap/{stem}.mat")[stem]
    with np.load(sample / f"Front-Facing/dataForAutoencoder/D-Mocap/K1_{seq_id}_kinect.npz") as z:
        ak = z["data"]
    with np.load(sample / f"Front-Facing/dataForAutoencoder/Mocap/K1_{seq_id}_mocap_anim.npz") as z:
        am = z["data"]
    return fk, fm, ak, am


def raw_rear(sample: Path, seq_id: str):
    rk = sio.loadmat(sample / f"Rear-Facing/D-Mocap/K2_kinect_{seq_id}.mat")["rearKinect"]
    rm = sio.loadmat(sample / f"Rear-Facing/Mocap/K2_mocap_{seq_id}.mat")["rearMocap"]
    return rk, rm


@pytest.mark.slow
def test_sample_relations_of_formats_md_hold(sample):
    """docs/formats.md §3 on the raw files: .mat = npz[:, 1:] as (z, x, y); autoencoder Mocap =
    Front Mocap[:T] root-centred in X, Z and floored in Y; no NaN; MHAD16 bone lengths
    plausible."""
    ids = sample_ids(sample)
    assert len(ids) == 110
    longer = 0
    for seq_id in ids:
        fk, fm, ak, am = raw_front(sample, seq_id)
        t = fk.shape[0]
        assert fk.shape == (t, 16, 3) and ak.shape == am.shape == (t, 17, 3)
        assert not np.any(ak[:, 0]) and not np.any(am[:, 0])
        np.testing.assert_array_equal(fk, ak[:, 1:][..., [2, 0, 1]])
        assert fm.shape[0] >= t
        longer += fm.shape[0] > t
        expected = fm[:t].copy()
        expected[..., 0] -= fm[:t, :1, 0]
        expected[..., 2] -= fm[:t, :1, 2]
        expected[..., 1] -= fm[:t, :, 1].min()
        np.testing.assert_allclose(am[:, 1:], expected, rtol=0, atol=1e-9)
        # the D-Mocap is centred on its own root, not on the mocap's
        assert not np.any(ak[:, 1, [0, 2]])
        rk, rm = raw_rear(sample, seq_id)
        assert rk.shape == rm.shape and rk.shape[1:] == (16, 3)
        assert not np.isnan(fk).any() and not np.isnan(rk).any() and not np.isnan(rm).any()
    # docs/formats.md §3: 44 of 659 front Mocap .mat files are longer; none of them is in S01-S02
    assert longer == 0
    # joint order: the mocap's femurs (hip→knee) and shins are the long bones, ~400 mm
    _, fm, _, _ = raw_front(sample, "S01_A01_R01")
    bones = MHAD16.bone_lengths_mm(fm).mean(axis=0)
    femur = [i for i, (c, p) in enumerate(MHAD16.bones()) if (c, p) in ((2, 1), (6, 5))]
    assert all(350 < bones[i] < 500 for i in femur)


def independent_front_errors(sample: Path):
    """Per joint sample distances (N, 16) computed from the raw files alone: Front D-Mocap .mat
    with (z, x, y) undone against the autoencoder Mocap npz (joint 0 dropped)."""
    errors = []
    for seq_id in sample_ids(sample):
        fk, _fm, _ak, am = raw_front(sample, seq_id)
        dmocap = np.stack([fk[..., 1], fk[..., 2], fk[..., 0]], axis=-1)
        errors.append(np.sqrt(((dmocap - am[:, 1:]) ** 2).sum(axis=-1)))
    return np.concatenate(errors)


def assert_report_matches(report, err: np.ndarray):
    n = err.shape[0]
    assert report.overall.n_samples == err.size and report.overall.n_frames == n
    np.testing.assert_allclose(report.overall.mean_mm, err.mean(), rtol=1e-6)
    np.testing.assert_allclose(report.overall.median_mm, np.median(err), rtol=1e-6)
    assert abs(report.overall.frac_over - (err > 200).mean()) <= 2 / err.size
    for j, s in enumerate(report.per_joint):
        assert s.n_frames == n
        np.testing.assert_allclose(s.mean_mm, err[:, j].mean(), rtol=1e-6)
        np.testing.assert_allclose(s.median_mm, np.median(err[:, j]), rtol=1e-6, atol=1e-4)
        assert abs(s.frac_over - (err[:, j] > 200).mean()) <= 2 / n
        np.testing.assert_allclose(s.rmse_mm, np.sqrt((err[:, j] ** 2).mean() / 3), rtol=1e-6)


@pytest.mark.slow
def test_sample_figures_from_shards_equal_the_raw_files(sample, imported):
    front_dir, _ = imported
    report = compare(front_dir, front_dir, field_b="reference")
    err = independent_front_errors(sample)
    assert_report_matches(report, err)
    assert report.joint_names == MHAD16.joint_names and len(report.sequences) == 110
    # "root-relative" in the published figures is the autoencoder frame: X and Z relative to
    # each skeleton's own root, Y not. Subtracting joint 0 in all three axes makes joint 0's
    # error exactly 0, but the release reports a 9 mm median for it; ours is the Y gap alone.
    assert abs(report.per_joint[0].median_mm - PUBLISHED["joint_medians_mm"][0]) < 3
    assert report.per_joint[0].rmse_xyz_mm[0] == 0 and report.per_joint[0].rmse_xyz_mm[2] == 0
    json.loads(report.to_json())
    print("\nsample front (S01-S02) vs published full set:\n" + report.format())


@pytest.mark.slow
def test_sample_rear_figures_and_world_frame(sample, imported):
    _, rear_dir = imported
    report = compare(rear_dir, rear_dir, field_b="reference")
    errs, heights, neck_gaps = [], [], []
    neck = MHAD16.index("Neck")
    for seq_id in sample_ids(sample):
        rk, rm = raw_rear(sample, seq_id)
        errs.append(np.sqrt(((rk - rm) ** 2).sum(axis=-1)))
        heights.append(rm[..., 1].min())
        neck_gaps.append(np.median(rk[:, neck, 1]) - np.median(rm[:, neck, 1]))
    assert_report_matches(report, np.concatenate(errs))
    ds = mhad_ext.open_dataset(rear_dir)
    seq = ds["S01_A01_R01"]
    rk, rm = raw_rear(sample, "S01_A01_R01")
    np.testing.assert_array_equal(seq.positions, rk.astype(np.float32))
    # world frame, Y up: the mocap never goes below the floor, its Neck is ~1.3 m up, and the
    # D-Mocap's Neck height agrees with it in every sequence (its hips and legs do not: the rear
    # set is poor below the waist, e.g. hips up to 0.6 m too high)
    assert min(heights) > 0
    assert 1200 < np.median(seq.arrays["reference"][:, neck, 1]) < 1700
    assert max(abs(g) for g in neck_gaps) < 100
    print("\nsample rear (S01-S02):\n" + report.format())


@pytest.mark.slow
def test_sample_rear_set_error_is_what_the_note_and_readme_say(sample, imported):
    """The figures of REAR_SET_NOTE and README.md (experiments/rear_set_error.py): per-joint mean
    error of the rear set in the world frame, and neither a time shift nor a left/right swap
    brings it down."""
    front_dir, rear_dir = imported
    rear = compare(rear_dir, rear_dir, field_b="reference")
    front = compare(front_dir, front_dir, field_b="reference")
    per_joint = np.array([rear.joint(n).mean_mm for n in MHAD16.joint_names])
    assert per_joint.mean() == pytest.approx(389.5, abs=0.5)
    assert np.array([front.joint(n).mean_mm for n in MHAD16.joint_names]).mean() == \
        pytest.approx(96.3, abs=0.5)
    legs = [MHAD16.index(n) for n in ("LKnee", "LAnkle", "LToe", "RKnee", "RAnkle", "RToe")]
    assert 440 < per_joint[legs].min() and per_joint[legs].max() < 820
    upper = [MHAD16.index(n) for n in ("Neck", "LShoulder", "RShoulder")]
    assert 30 < per_joint[upper].min() and per_joint[upper].max() < 90
    assert f"{per_joint.mean():.0f} mm in the world frame" in REAR_SET_NOTE
    swap = [0, 5, 6, 7, 8, 1, 2, 3, 4, 9, 13, 14, 15, 10, 11, 12]
    seqs = [(s.positions.astype(float), s.reference_positions.astype(float))
            for s in mhad_ext.open_dataset(rear_dir)]

    def pooled(shift=0, swapped=False):
        e = []
        for x, r in seqs:
            x = x[:, swap] if swapped else x
            a, b = (x[shift:], r[:len(r) - shift]) if shift >= 0 else (x[:shift], r[-shift:])
            e.append(np.linalg.norm(a - b, axis=-1).mean(axis=0) * len(a))
        return float(np.sum(e) / sum(len(x) - abs(shift) for x, _ in seqs) / 16)

    unshifted = pooled()
    assert all(pooled(k) > unshifted for k in range(-15, 16) if k)
    assert pooled(swapped=True) > unshifted


@pytest.mark.slow
def test_sample_opens_like_built_data(sample, imported):
    front_dir, _ = imported
    ds = mhad_ext.open_dataset(front_dir)
    assert len(ds) == 110 and ds.version == "1.0.0" and ds.ids == sample_ids(sample)
    lengths = {r["n_frames"] for r in Manifest.load(front_dir).rows("published").values()}
    assert sum(r["n_frames"] for r in Manifest.load(front_dir).rows("published").values()) \
        == sum(sio.loadmat(sample / f"Front-Facing/D-Mocap/K1_kinect_{i}.mat")["frontKinect"]
               .shape[0] for i in ds.ids)
    assert min(lengths) >= 30
    for seq_id in ("S01_A01_R01", "S02_A11_R05"):
        seq = ds[seq_id]
        fk = raw_front(sample, seq_id)[0]
        assert seq.n_frames == fk.shape[0] and seq.units == "mm"
        assert seq.joint_names == MHAD16.joint_names and seq.parents == MHAD16.parents
    assert len(ds.filter(subject=2, action=[1, 4])) == 10
    df = ds.filter(ids=["S01_A01_R01"]).to_dataframe()
    assert len(df) == ds["S01_A01_R01"].n_frames * 16 and df["valid"].all()
