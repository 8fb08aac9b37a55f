"""Cross-subject autoencoders in ``evaluate``: each fold's model never trains on its held-out
subject, each subject is evaluated with its own fold's model, the model cache reuses only an
identical training, and a dataset of one subject is refused. Tiny two-subject datasets written
here (the walking figure of tests/motions.py), 2 training epochs."""
from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason='PyTorch is the optional extra mhad-ext[enhance]')

from motions import walking_figure  # noqa: E402

from mhad_ext.algorithms.metrics import mpjpe_mm  # noqa: E402
from mhad_ext.cli import main  # noqa: E402
from mhad_ext.core.errors import ConfigError  # noqa: E402
from mhad_ext.core.sequence import Sequence  # noqa: E402
from mhad_ext.core.skeletons import MHAD16, MHAD16P  # noqa: E402
from mhad_ext.evaluation import (  # noqa: E402
    METHODS,
    MethodContext,
    ae_training_notes,
    cross_subject_ae,
    evaluate_dataset,
    run_methods,
)
from mhad_ext.methods import latent  # noqa: E402
from mhad_ext.methods.autoencoder import MotionModel  # noqa: E402
from mhad_ext.shards.dataset import open_dataset  # noqa: E402
from mhad_ext.shards.manifest import Manifest  # noqa: E402
from mhad_ext.shards.store import content_hash, write_shard  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")
FAST = dict(epochs=2, window_frames=40, step_frames=20)
"""Each 120-frame sequence gives 5 windows of 40 frames (starts 0, 20, …, 80)."""


def published_like(root, subjects=(1, 2), per_subject=2, frames=120, noise_mm=30.0, seed=0):
    """A version folder like an imported release: D-Mocap ``positions`` = the mocap
    ``reference`` of a walking figure + white noise, MHAD16 in mm at 30 Hz."""
    rng = np.random.default_rng(seed)
    man = Manifest.new(root, dataset="mhad_xs_test", dataset_version="1.0.0")
    man.data["pipeline"] = {"final_stage": "published"}
    for s in subjects:
        for a in range(1, per_subject + 1):
            ref = walking_figure(frames, rng, height_scale=1.0 + 0.05 * s, walk_mm_s=400.0)
            x = ref + rng.normal(0, noise_mm, ref.shape)
            ok = np.ones((frames, 16), bool)
            seq = Sequence(f"S{s:02d}_A{a:02d}_R01",
                           {"time_s": np.arange(frames) / 30.0, "positions": x.astype(np.float32),
                            "mask": ok, "reference": ref.astype(np.float32), "reference_mask": ok},
                           MHAD16.joint_names, MHAD16.parents, 30.0, "test",
                           reference="reference", position_fields=("positions", "reference"),
                           array_units={"time_s": "s"}, fingerprint=f"fp-S{s:02d}-{a}")
            write_shard(root / "published" / f"{seq.id}.h5", [seq], dataset="mhad_xs_test",
                        dataset_version="1.0.0", stage="published")
            man.set_row("published", seq.id, {"status": "ok", "shard": f"published/{seq.id}.h5",
                                               "fingerprint": seq.fingerprint,
                                               "n_frames": frames})
    man.save()
    return root


def cmu_like_shard(path, frames=100, seed=5):
    """One clean CMU-like MHAD16P shard (phantom first) with a corrupted primary field."""
    x = walking_figure(frames, np.random.default_rng(seed), walk_mm_s=600.0)
    p = x[:, :1].copy()
    p[..., 1] = 0.0
    clean = np.concatenate([p, x], axis=1)
    ok = np.ones((frames, 17), bool)
    seq = Sequence("cmu_01_01", {"time_s": np.arange(frames) / 30.0,
                                 "corrupted": (clean + 50.0).astype(np.float32), "mask": ok,
                                 "clean": clean.astype(np.float32), "clean_mask": ok},
                   MHAD16P.joint_names, MHAD16P.parents, 30.0, "CMU ASF/AMC test",
                   primary="corrupted", reference="clean", position_fields=("corrupted", "clean"),
                   array_units={"time_s": "s"}, fingerprint="fp-cmu", attrs={"subject": 1})
    write_shard(path, [seq], dataset="cmu_test", dataset_version="0.1.0", stage="simulate")
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return published_like(tmp_path_factory.mktemp("xs") / "v")


@pytest.mark.slow
def test_each_fold_trains_on_the_other_subject_only(dataset, tmp_path):
    ds = open_dataset(dataset)
    cmu = cmu_like_shard(tmp_path / "cmu.h5")   # CMU's subject 1 is not MHAD's S01
    models = cross_subject_ae(ds, extra_train=[(cmu, "clean")], model_dir=tmp_path / "m",
                              log=lambda *a: None, **FAST)
    assert sorted(models) == [1, 2]
    for test, other in ((1, 2), (2, 1)):
        model = models[test]
        used = model.training["fingerprints"]
        ids = [u["id"] for u in used]
        assert not [i for i in ids if i.startswith(f"S{test:02d}_")]
        assert ids == ["cmu_01_01", f"S{other:02d}_A01_R01", f"S{other:02d}_A02_R01"]
        for u in used[1:]:     # the held-in subject's mocap, by content
            seq = ds[u["id"]]
            assert (u["field"], u["windows"]) == ("reference", 5)
            assert u["content_sha256"] == content_hash({"reference": seq.arrays["reference"]})
        assert (used[0]["field"], used[0]["windows"]) == ("clean", 4)   # 100 frames: 0…60
        assert model.training["windows"] == 14 and model.training["held_out_subject"] == test
        assert model.hyperparameters["epochs"] == 2 and model.hyperparameters["lr"] == 3e-4
        saved = MotionModel.load(tmp_path / "m" / f"ae_heldout_S{test:02d}.pt")
        assert saved.training["fingerprints"] == used
    assert not torch.equal(models[1].network.encoder.weight, models[2].network.encoder.weight)
    with pytest.raises(ConfigError, match="held-out subject S01 would train on S01_A01_R01"):
        cross_subject_ae(ds, extra_train=[dataset], log=lambda *a: None, **FAST)


@pytest.mark.slow
def test_model_cache_reuses_only_the_same_training(dataset, tmp_path):
    logs = []
    first = cross_subject_ae(dataset, model_dir=tmp_path, log=logs.append, **FAST)
    assert sum("training the autoencoder" in m for m in logs) == 2
    files = {s: tmp_path / f"ae_heldout_S{s:02d}.pt" for s in (1, 2)}
    stamp = {s: (f.stat().st_mtime_ns, f.read_bytes()) for s, f in files.items()}

    logs.clear()
    again = cross_subject_ae(dataset, model_dir=tmp_path, log=logs.append, **FAST)
    assert not any("training the autoencoder" in m or "retraining" in m for m in logs)
    assert sum("reusing" in m for m in logs) == 2
    for s in (1, 2):
        assert (files[s].stat().st_mtime_ns, files[s].read_bytes()) == stamp[s]
        assert torch.equal(again[s].network.encoder.weight, first[s].network.encoder.weight)
        assert again[s].training["history"] == first[s].training["history"]

    logs.clear()
    longer = cross_subject_ae(dataset, model_dir=tmp_path, log=logs.append,
                              **{**FAST, "epochs": 3})
    assert sum("retraining" in m and "epochs" in m for m in logs) == 2
    logs.clear()
    turned = cross_subject_ae(dataset, log=logs.append, **{**FAST, "augment_yaw": True})
    assert all(turned[s].hyperparameters["augment_yaw"] for s in (1, 2))
    assert not any(first[s].hyperparameters["augment_yaw"] for s in (1, 2))
    assert "random yaw rotations" in "\n".join(ae_training_notes(turned))
    for s in (1, 2):
        assert len(longer[s].training["history"]) == 3
        assert MotionModel.load(files[s]).hyperparameters["epochs"] == 3
        assert files[s].read_bytes() != stamp[s][1]

    logs.clear()
    files[1].write_bytes(b"not a model")
    other_step = cross_subject_ae(dataset, model_dir=tmp_path, log=logs.append,
                                  **{**FAST, "epochs": 3, "step_frames": 40})
    assert any("S01.pt: the file cannot be reused" in m for m in logs)
    assert any("S02.pt: its recorded step_frames, training data" in m for m in logs)
    assert other_step[2].training["windows"] == 6        # starts 0, 40, 80 per sequence
    assert MotionModel.load(files[1]).training["step_frames"] == 40


@pytest.mark.slow
def test_evaluate_cross_subject_runs_each_subject_with_its_fold(dataset, tmp_path):
    methods = ("raw", "tkf", "ae", "tkf-a", "tkf-a-bones")
    r = evaluate_dataset(dataset, methods=methods, cross_subject=True, ae_training=FAST,
                         out_dir=tmp_path / "rep", log=lambda *a: None)
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert not rep["skipped"]
    for m in methods:
        assert np.isfinite(rep["methods"][m]["mpjpe_mm"]) and rep["methods"][m]["coverage"] == 1
    assert sorted(p.name for p in (tmp_path / "rep" / "models").iterdir()) == [
        "ae_heldout_S01.pt", "ae_heldout_S02.pt"]
    # S01's figures come from S01's fold model, not from the other fold's
    ds = open_dataset(dataset)
    s01 = [ds[i] for i in ds.ids if i.startswith("S01_")]
    ref = np.concatenate([s.reference_positions for s in s01])

    def ae_mpjpe(model):
        return mpjpe_mm(np.concatenate([latent.ae_only(s.positions, s.mask, model,
                                                       hip_filter={"fps": s.fps})
                                        for s in s01]), ref)

    fold = r["fold_models"]
    got = rep["per_subject"]["S01"]["methods"]["ae"]["mpjpe_mm"]
    assert got == pytest.approx(ae_mpjpe(fold[1]["ae"]), rel=1e-9)
    assert got != pytest.approx(ae_mpjpe(fold[2]["ae"]), rel=1e-3)
    assert rep["per_subject"]["S02"]["n_sequences"] == 2
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Autoencoder for **S01**" in md and "subject S02, 2 sequences, 10 windows" in md
    assert "2 epochs, batch 16, Adam lr 0.0003" in md
    assert "No parameter was fitted or tuned on the evaluated subject" in md
    assert "| tkf-a | " in md and "paper's order" in md

    # tkf-a-bones is TKF-A with the bone-length term of weight 1
    seq = s01[0]
    ctx = MethodContext(fps=30.0, skeleton=MHAD16, models={"ae": fold[1]["ae"]})
    out, _, _ = run_methods(seq.positions, seq.mask, ctx, ["tkf-a", "tkf-a-bones"])
    want = latent.tkf_a(seq.positions.astype(np.float64), seq.mask, fold[1]["ae"], fps=30.0,
                        bone_weight=1.0)
    np.testing.assert_allclose(out["tkf-a-bones"], want, atol=1e-6)
    assert np.abs(out["tkf-a-bones"] - out["tkf-a"]).max() > 1.0
    assert "bone-length" in METHODS["tkf-a-bones"].description


@pytest.mark.slow
def test_cli_cross_subject_and_its_misuse(dataset, tmp_path, capsys):
    assert main(["evaluate", str(dataset), "--cross-subject", "--ae-epochs", "1",
                 "--methods", "raw,ae", "--out", str(tmp_path / "rep")]) == 0
    model = MotionModel.load(tmp_path / "rep" / "models" / "ae_heldout_S02.pt")
    assert model.hyperparameters["epochs"] == 1 and model.hyperparameters["window_frames"] == 120
    assert model.training["windows"] == 2            # one 120-frame window per S01 sequence
    assert "ae" in json.loads((tmp_path / "rep" / "report.json").read_text())["methods"]
    capsys.readouterr()
    assert main(["evaluate", str(dataset), "--ae-epochs", "1"]) == 2
    assert "--cross-subject" in capsys.readouterr().err
    assert main(["evaluate", str(dataset), "--ae-augment-yaw"]) == 2
    assert "--cross-subject" in capsys.readouterr().err


def test_fewer_than_two_subjects_is_refused(tmp_path):
    one = published_like(tmp_path / "v", subjects=(3,))
    with pytest.raises(ConfigError, match="at least 2 subjects.*has 1 \\(S03\\)"):
        cross_subject_ae(one, log=lambda *a: None, **FAST)
    with pytest.raises(ConfigError, match="at least 2 subjects"):
        evaluate_dataset(one, methods=("raw", "ae"), cross_subject=True, out_dir=tmp_path / "r",
                         log=lambda *a: None)


@pytest.mark.slow
def test_sequences_shorter_than_the_window_fail_before_any_training(tmp_path, capsys):
    """60-frame sequences and the default 120-frame window: the error comes before BRACE or any
    autoencoder is trained, names the length and --ae-window, and following it works."""
    short = published_like(tmp_path / "v", frames=60, noise_mm=150.0)   # BRACE needs gross errors
    args = ["evaluate", str(short), "--cross-subject", "--ae-epochs", "1",
            "--methods", "raw,brace,ae", "--out", str(tmp_path / "rep")]
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert "training" not in out and not (tmp_path / "rep" / "models").exists()
    assert "no training window of 120 frames" in err and "has 60 frames" in err
    assert "use a shorter --ae-window (an even number of frames, at most 60)" in err
    assert main(args + ["--ae-window", "60"]) == 0
    model = MotionModel.load(tmp_path / "rep" / "models" / "ae_heldout_S01.pt")
    assert model.hyperparameters["window_frames"] == 60 and model.training["windows"] == 2
    capsys.readouterr()
    for bad in ("59", "0"):
        assert main(args + ["--ae-window", bad]) == 2
        assert "--ae-window must be an even number of frames" in capsys.readouterr().err
    assert main(["evaluate", str(short), "--ae-window", "60"]) == 2
    assert "--cross-subject" in capsys.readouterr().err


def test_train_ae_says_how_long_the_data_is(tmp_path, capsys):
    short = published_like(tmp_path / "v", frames=60)
    assert main(["train-ae", "--train", str(short), "--skeleton", "mhad16", "--out",
                 str(tmp_path / "m.pt"), "--epochs", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no training window of 240 frames in 4 sequences: the longest has 60 frames" in err
    assert "a shorter --window (an even number of frames, at most 60)" in err
    assert main(["train-ae", "--train", str(short), "--skeleton", "mhad16", "--out",
                 str(tmp_path / "m.pt"), "--epochs", "1", "--no-progress", "--window", "60"]) == 0
