"""Builders the tests share, in one module (``from helpers import make_seq``): the repository's
paths, the real-sample locator, a build of a pipeline, the toy pipeline, and small datasets
(shards, a noisy imported release, the authors' release layout) written with known contents.

Fixtures live in conftest.py; plain functions live here, so that no test module imports
another test module. bench/ imports nothing from tests/ (it keeps its own builders).
tests/ is on sys.path (pyproject.toml, ``[tool.pytest.ini_options] pythonpath``), so the
tests in every subfolder, and the processes they spawn, import this module by its name.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from mhad_ext.core.sequence import Sequence
from mhad_ext.core.skeletons import MHAD16
from mhad_ext.shards.dataset import open_dataset
from mhad_ext.shards.manifest import Manifest
from mhad_ext.shards.store import file_sha256, write_shard

TESTS = Path(__file__).resolve().parent
PLUGINS = TESTS / "plugins"
REPO = TESTS.parent
SHARED_DATA = REPO.parent / "shared" / "data"


# --- the real samples, builds and the toy pipeline (tests/plugins/toy_stages.py) -----------------

def shared_data(*parts) -> Path:
    """A path under ../shared/data, skipping the test when the real samples are absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real sample data not available at {p} (only on development machines)")
    return p


def build_dataset(pipeline, raw, out, *overrides, **options):
    """``mhad_ext.build(pipeline, out=out, raw_root=raw, overrides=overrides, **options)``,
    silent and without the evaluation report unless ``report=True``: the
    :class:`~mhad_ext.stages.runner.BuildResult` (``.summaries`` by stage, ``.version_dir``, ``.ok``)."""
    import mhad_ext

    options.setdefault("report", False)
    return mhad_ext.build(pipeline, out=out, raw_root=raw, overrides=list(overrides), **options)


TOY_TOML = """
[dataset]
name = "toy"
version = "1.2.3"
description = "engine test dataset"
[dataset.release_notes]
"1.2.3" = "test release"

[pipeline]
stages = {stages}
plugins = ["toy_stages"]

[stages.toy_source]
delay_s = {delay}
"""


TOY_STAGES = ("toy_source", "toy_scale", "toy_shift")


def make_inputs(raw: Path, n: int, frames: int = 20, seed: int = 0) -> None:
    """``n`` toy raw files seq00.txt, ...: ``frames`` rows of 3 joints x 3 coordinates (mm),
    one missing joint sample (row 3, joint 1)."""
    rng = np.random.default_rng(seed)
    raw.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        x = rng.normal(0, 100, (frames, 9))
        x[3, 3:6] = np.nan          # one missing joint sample
        np.savetxt(raw / f"seq{i:02d}.txt", x, fmt="%.5f")


def make_toy(root: Path, n: int = 6, stages=TOY_STAGES, delay_s: float = 0.0, **inputs):
    """(pipeline TOML, raw folder of ``n`` toy sequences, output folder) under ``root``."""
    raw = root / "raw"
    make_inputs(raw, n, **inputs)
    pipe = root / "toy.toml"
    pipe.write_text(TOY_TOML.format(stages=list(stages), delay=delay_s).replace("'", '"'))
    return pipe, raw, root / "out"


# --- shards and version folders ------------------------------------------------------------------

def make_seq(seq_id="S01_A04_R02", frames=50, seed=0, reference=True):
    """A seeded MHAD16 sequence (mm, 30 Hz) with about 10 % missing samples (NaN, mask False),
    a reference, and small extra arrays."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 300, (frames, 16, 3)).astype(np.float32)
    m = rng.random((frames, 16)) > 0.1
    x[~m] = np.nan
    arrays = {"time_s": np.arange(frames) / 30.0, "positions": x, "mask": m,
              "R": np.eye(3), "confidence": rng.random((frames, 16)).astype(np.float32)}
    fields = ("positions",)
    if reference:
        arrays["reference"] = rng.normal(0, 300, (frames, 16, 3)).astype(np.float32)
        arrays["reference_mask"] = np.ones((frames, 16), bool)
        fields = ("positions", "reference")
    return Sequence(seq_id, arrays, MHAD16.joint_names, MHAD16.parents, 30.0, source="test",
                    reference="reference" if reference else None, position_fields=fields,
                    array_units={"R": "1", "confidence": "1"}, params={"window_frames": 7},
                    fingerprint="ab" * 32, attrs={"kinect": "K01"})


def write_dataset(root, seqs, stage="debias"):
    """A version folder with a manifest, as a build writes it."""
    man = Manifest.new(root, dataset="mhad_extended", dataset_version="0.1.0")
    man.data["pipeline"] = {"final_stage": stage}
    for s in seqs:
        write_shard(root / stage / f"{s.id}.h5", [s], dataset="mhad_extended",
                    dataset_version="0.1.0", stage=stage)
        man.set_row(stage, s.id, {"status": "ok", "shard": f"{stage}/{s.id}.h5",
                                  "fingerprint": s.fingerprint, "meta": {"kinect": "K01"},
                                  "n_frames": s.n_frames})
    man.save()
    return root


def read_in_child(path):
    """The sum of every position of the dataset at ``path`` (a worker of a spawned pool)."""
    ds = open_dataset(path)
    return float(np.nansum([np.nansum(s.positions) for s in ds]))


# --- a sequence with every kind of array, and a version folder with sha256 rows ------------------

def make_rich_seq(seq_id, frames, seed, *, reference=True, r_shape=(3, 3)):
    """A sequence with NaN gaps (odd NaN payloads too), a reference, per-frame and per-sequence
    extra arrays; ``r_shape`` varies an extra array's shape between sequences."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 300, (frames, 16, 3)).astype(np.float32)
    m = rng.random((frames, 16)) > 0.1
    x[~m] = np.nan
    if (~m).any():                       # a NaN with another payload must survive bit for bit
        i, j = np.argwhere(~m)[0]
        x[i, j] = np.frombuffer(np.uint32(0x7FC00123).tobytes(), np.float32)[0]
    arrays = {"time_s": np.arange(frames) / 30.0, "positions": x, "mask": m,
              "R": rng.normal(size=r_shape), "count": rng.integers(0, 9, (frames,), np.int32),
              "confidence": rng.random((frames, 16)).astype(np.float32)}
    fields = ("positions",)
    if reference:
        arrays["reference"] = rng.normal(0, 300, (frames, 16, 3)).astype(np.float32)
        arrays["reference_mask"] = np.ones((frames, 16), bool)
        fields = ("positions", "reference")
    return Sequence(seq_id, arrays, MHAD16.joint_names, MHAD16.parents, 30.0,
                    source=f"test {seq_id}", reference="reference" if reference else None,
                    position_fields=fields,
                    array_units={"R": "1", "count": "1", "confidence": "probability"},
                    params={"window_frames": 7, "sigma_mm": 1.5}, fingerprint="ab" * 32,
                    attrs={"kinect": "K01", "subject": int(seq_id[1:3]),
                           "metrics": {"mean_mm": 1.25}, "_provenance": {"stage": "debias"}})


def write_dataset_with_sha256(root, seqs, stage="debias"):
    """A version folder with a manifest whose rows carry each shard's sha256, as a build's."""
    man = Manifest.new(root, dataset="mhad_extended", dataset_version="0.1.0")
    man.data["pipeline"] = {"final_stage": stage}
    for s in seqs:
        shard = root / stage / f"{s.id}.h5"
        write_shard(shard, [s], dataset="mhad_extended", dataset_version="0.1.0", stage=stage)
        man.set_row(stage, s.id, {"status": "ok", "shard": f"{stage}/{s.id}.h5",
                                  "fingerprint": s.fingerprint, "sha256": file_sha256(shard),
                                  "meta": {"kinect": "K01", "subject": s.attrs["subject"]},
                                  "n_frames": s.n_frames})
    man.save()
    return root


# --- a noisy imported release (for the evaluation) -----------------------------------------------

def noisy_dataset(root, n=3, frames=300, sigma=40.0, seed=0, reference=True, gaps=(),
                  input_record=None, attrs=None):
    """A version folder of smooth motion plus white noise, like an imported release.

    ``gaps``: (joint, first frame, end frame) where the input is missing in every sequence;
    ``input_record``: the manifest's ``input`` entry (what a build records about its raw
    input); ``attrs``: attributes of every sequence."""
    rng = np.random.default_rng(seed)
    man = Manifest.new(root, dataset="mhad_test", dataset_version="1.0.0")
    man.data["pipeline"] = {"final_stage": "published"}
    if input_record is not None:
        man.data["input"] = input_record
    t = np.arange(frames) / 30.0
    for i in range(n):
        base = rng.normal(0, 300, (1, 16, 3))
        ref = base + 200 * np.sin(2 * np.pi * 0.5 * t[:, None, None] + rng.uniform(0, 6, (1, 16, 3)))
        x = ref + rng.normal(0, sigma, ref.shape)
        mask = np.ones((frames, 16), bool)
        for joint, start, stop in gaps:
            mask[start:stop, joint] = False
            x[start:stop, joint] = np.nan
        arrays = {"time_s": t, "positions": x.astype(np.float32), "mask": mask}
        fields = ("positions",)
        if reference:
            arrays.update(reference=ref.astype(np.float32),
                          reference_mask=np.ones((frames, 16), bool))
            fields = ("positions", "reference")
        seq = Sequence(f"S0{i + 1}_A01_R01", arrays, MHAD16.joint_names, MHAD16.parents, 30.0,
                       "test", reference="reference" if reference else None,
                       position_fields=fields, attrs=dict(attrs or {}))
        write_shard(root / "published" / f"{seq.id}.h5", [seq], dataset="mhad_test",
                    dataset_version="1.0.0", stage="published")
        man.set_row("published", seq.id, {"status": "ok", "shard": f"published/{seq.id}.h5",
                                           "fingerprint": "x", "n_frames": frames})
    man.save()
    return root


# --- the tiny autoencoder ------------------------------------------------------------------------

TINY_AE = dict(epochs=30, batch_size=8, lr=3e-3, alpha_l1=1e-3, seed=0, progress=False,
               n_hidden=32)
"""A tiny model that trains in about 2 s: 32 hidden units, 32 windows of 48 frames."""


# --- the arrays of a toy build -------------------------------------------------------------------

def arrays_of(out: Path, stage="toy_shift"):
    ds = open_dataset(out / "toy" / "1.2.3", stage=stage)
    return {s.id: {k: v.copy() for k, v in s.arrays.items()} for s in ds}


def assert_same_arrays(a, b):
    assert a.keys() == b.keys()
    for sid in a:
        assert a[sid].keys() == b[sid].keys()
        for k in a[sid]:
            np.testing.assert_array_equal(a[sid][k], b[sid][k])


# --- the authors' release layout (docs/formats.md §3) --------------------------------------------

def ae_frame(world):
    """The release's autoencoder frame, written out independently: X, Z minus joint 0 per frame,
    Y minus the sequence's lowest mocap Y."""
    out = world.copy()
    out[..., 0] -= world[:, :1, 0]
    out[..., 2] -= world[:, :1, 2]
    return out


def with_phantom(x):
    return np.concatenate([np.zeros((x.shape[0], 1, 3)), x], axis=1)


def write_release(root: Path, ids=("S01_A01_R01", "S01_A02_R01", "S02_A01_R03"),
                  frames=(12, 15, 9), extra_mocap=(0, 4, 0), seed=0):
    """Front and rear folders of a release; returns the arrays the import must reproduce."""
    rng = np.random.default_rng(seed)
    dirs = {k: root / k for k in ("Front-Facing/D-Mocap", "Front-Facing/Mocap",
                                  "Front-Facing/dataForAutoencoder/D-Mocap",
                                  "Front-Facing/dataForAutoencoder/Mocap",
                                  "Rear-Facing/D-Mocap", "Rear-Facing/Mocap")}
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    truth = {}
    for seq_id, n, extra in zip(ids, frames, extra_mocap):
        mocap_world = rng.normal(0, 300, (n + extra, 16, 3)) + [500.0, 900.0, 300.0]
        kin_world = mocap_world[:n] + rng.normal(0, 40, (n, 16, 3))
        floor = mocap_world[:n, :, 1].min()
        mocap_ae = ae_frame(mocap_world[:n])
        mocap_ae[..., 1] -= floor
        kin_ae = ae_frame(kin_world)
        kin_ae[..., 1] -= floor
        sio.savemat(dirs["Front-Facing/D-Mocap"] / f"K1_kinect_{seq_id}.mat",
                    {"frontKinect": kin_ae[..., [2, 0, 1]]})          # stored as (z, x, y)
        stem = f"K1_mocap_{seq_id}"
        sio.savemat(dirs["Front-Facing/Mocap"] / f"{stem}.mat", {stem: mocap_world})
        np.savez(dirs["Front-Facing/dataForAutoencoder/D-Mocap"] / f"K1_{seq_id}_kinect.npz",
                 data=with_phantom(kin_ae))
        np.savez(dirs["Front-Facing/dataForAutoencoder/Mocap"] / f"K1_{seq_id}_mocap_anim.npz",
                 data=with_phantom(mocap_ae))
        rear_mocap = mocap_world[:n] + [3.0, 0.0, -2.0]
        rear_kin = rear_mocap + rng.normal(0, 300, (n, 16, 3))
        sio.savemat(dirs["Rear-Facing/D-Mocap"] / f"K2_kinect_{seq_id}.mat", {"rearKinect": rear_kin})
        sio.savemat(dirs["Rear-Facing/Mocap"] / f"K2_mocap_{seq_id}.mat", {"rearMocap": rear_mocap})
        truth[seq_id] = {"front": (kin_ae, mocap_ae, mocap_world[:n], floor, extra),
                         "rear": (rear_kin, rear_mocap)}
    return truth


def dask_tasks_done(address: str) -> dict[str, int]:
    """{function name: tasks of it the scheduler at ``address`` has seen finish}: what ran on
    the cluster (a Dask task's key prefix: its function's name without leading underscores)."""
    from dask.distributed import Client

    def done(dask_scheduler) -> dict:  # local: sent by value, the scheduler has no conftest
        return {name: p.state_counts.get("memory", 0)
                for name, p in dask_scheduler.task_prefixes.items()}

    with Client(address, timeout=30) as client:
        return client.run_on_scheduler(done)


def batched_equals_alone(method, xs, masks, ctxs, atol_mm: float = 1e-9) -> list:
    """``method.run_many`` of the sequences, each output checked against ``method.run`` of its
    sequence alone: the same shape, the same missing samples and within ``atol_mm``. Returns
    the batched outputs."""
    assert method.many is not None, f"{method.name} has no batched form"
    many = method.run_many(xs, masks, ctxs)
    for x, mask, ctx, out in zip(xs, masks, ctxs, many):
        alone = np.asarray(method.run(x, mask, ctx))
        assert out.shape == alone.shape == np.shape(x)
        assert np.array_equal(np.isnan(out), np.isnan(alone))
        assert np.nanmax(np.abs(out - alone)) < atol_mm
    return many
