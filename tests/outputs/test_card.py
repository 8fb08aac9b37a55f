"""What `mhad_ext card` writes, checked by real readers: the card's file description against
what h5py reads from a shard, and croissant.json loaded, validated and read by mlcroissant."""
from __future__ import annotations

import hashlib
import json
import re

import h5py
import numpy as np
import pytest
from helpers import make_rich_seq, write_dataset_with_sha256

from mhad_ext.cli import main
from mhad_ext.core.skeletons import MHAD16
from mhad_ext.outputs.card import render_card
from mhad_ext.shards.pack import write_pack

SEQS = {"S01_A01_R01": 50, "S01_A02_R01": 7, "S02_A01_R01": 300}


@pytest.fixture
def version(tmp_path):
    """A version folder of three sequences, each with a reference."""
    seqs = [make_rich_seq(sid, n, i) for i, (sid, n) in enumerate(SEQS.items())]
    return write_dataset_with_sha256(tmp_path / "v", seqs), {s.id: s for s in seqs}


def sha256_of(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --- the card's description of the files -------------------------------------------------------
def test_the_card_names_every_attribute_h5py_reads_and_when_gzip_is_used(version):
    vdir, _seqs = version
    files = next(p for p in render_card(vdir).split("\n\n") if p.startswith("Files:"))
    with h5py.File(vdir / "debias" / "S01_A01_R01.h5") as f:
        root, group = set(f.attrs), set(f["S01_A01_R01"].attrs)
        sizes = {n: (d.nbytes, d.compression) for n, d in f["S01_A01_R01"].items()}
    assert len(group) == 13 and f"the {len(group)} attributes" in files
    for name in root | group:
        assert f"`{name}`" in files, name
    # "those of at least N bytes are also gzip": N separates what h5py sees compressed or not
    n = int(re.search(r"at least ([\d,]+) bytes are also gzip", files).group(1).replace(",", ""))
    plain = [b for b, c in sizes.values() if c is None]
    gzip = [b for b, c in sizes.values() if c == "gzip"]
    assert plain and gzip and set(c for _b, c in sizes.values()) == {None, "gzip"}
    assert max(plain) < n <= min(gzip)
    assert "smaller ones are stored uncompressed" in files


# --- croissant.json ----------------------------------------------------------------------------
def load_croissant(vdir):
    """mlcroissant's Dataset of ``vdir/croissant.json``; it raises on validation errors, and
    the only warning allowed is the missing publication date (a build is not published)."""
    mlc = pytest.importorskip("mlcroissant")
    ds = mlc.Dataset(str(vdir / "croissant.json"))
    issues = ds.metadata.issues
    assert not issues.errors
    assert all("datePublished" in w for w in issues.warnings), issues.report()
    return ds


def text(v):
    return v.decode() if isinstance(v, bytes) else v


@pytest.mark.slow
def test_croissant_is_valid_and_its_records_are_the_data(version, capsys):
    vdir, seqs = version
    pack = write_pack(vdir).path
    assert main(["export", str(vdir), "--format", "parquet", "--field", "positions,reference",
                 "--out", str(vdir / "exports" / "parquet")]) == 0
    capsys.readouterr()
    assert main(["card", str(vdir)]) == 0
    assert f"wrote {vdir / 'croissant.json'}" in capsys.readouterr().out
    ds = load_croissant(vdir)
    doc = ds.metadata.to_json()
    assert {"joints", "sequences", "positions", "reference"} == \
        {rs.id for rs in ds.metadata.record_sets}

    joints = list(ds.records("joints"))
    assert [text(r["joints/name"]) for r in joints] == list(MHAD16.joint_names)
    assert [text(r["joints/parent"]) for r in joints] == \
        ["" if p < 0 else MHAD16.joint_names[p] for p in MHAD16.parents]

    rows = {text(r["sequences/sequence"]): r for r in ds.records("sequences")}
    assert sorted(rows) == sorted(seqs)
    for sid, r in rows.items():
        assert r["sequences/frames"] == SEQS[sid] and r["sequences/subject"] == int(sid[1:3])
        assert text(r["sequences/shard_sha256"]) == sha256_of(vdir / text(r["sequences/shard"]))

    # every frame record of both fields is the data the test made, in mm and s
    for field, mask in (("positions", "mask"), ("reference", "reference_mask")):
        recs = list(ds.records(field))
        assert len(recs) == sum(n * 16 for n in SEQS.values())
        for r in recs[::37]:
            seq = seqs[text(r[f"{field}/sequence"])]
            i, j = r[f"{field}/frame"], MHAD16.index(text(r[f"{field}/joint"]))
            assert r[f"{field}/time_s"] == seq.time_s[i]
            assert r[f"{field}/valid"] == seq.arrays[mask][i, j]
            got = np.array([r[f"{field}/{c}"] for c in "xyz"], dtype=np.float32)
            np.testing.assert_array_equal(got, seq.arrays[field][i, j])   # NaN where missing
    fields = {f["@id"]: f for rs in doc["recordSet"] for f in rs["field"]}
    assert all(fields[f"positions/{c}"]["unitText"] == "mm" for c in "xyz")
    assert fields["reference/time_s"]["unitText"] == "s"
    assert "mocap reference" in next(rs for rs in doc["recordSet"]
                                     if rs["@id"] == "reference")["description"]

    # the distribution: the pack and the files its record sets read, with their sha256
    raw = json.loads((vdir / "croissant.json").read_text())
    files = {n["@id"]: n for n in raw["distribution"]}
    assert files["packs/debias.pack"]["sha256"] == sha256_of(pack)
    assert files["sequences.csv"]["sha256"] == sha256_of(vdir / "sequences.csv")
    assert files["manifest.json"]["sha256"] == sha256_of(vdir / "manifest.json")
    assert files["shards-debias"]["includes"] == "debias/*.h5"
    assert files["shards-debias"]["encodingFormat"] == "application/x-hdf5"
    assert files["parquet-reference"]["includes"] == "exports/parquet/reference/*.parquet"
    # provenance of the stage, licences and citation
    assert "code version" in files["shards-debias"]["prov:wasGeneratedBy"]["name"]
    assert any("debias" in p for p in raw["rai:dataPreprocessingProtocol"])
    assert any("BSD-2-Clause" in li for li in raw["license"]) and "Ofli" in raw["citeAs"]


def test_without_a_parquet_export_croissant_says_how_to_add_frame_records(version):
    vdir, seqs = version
    assert main(["card", str(vdir), "--out", str(vdir.parent / "card.md")]) == 0
    ds = load_croissant(vdir)
    assert {rs.id for rs in ds.metadata.record_sets} == {"joints", "sequences"}
    assert len(list(ds.records("sequences"))) == len(seqs)
    assert "--format parquet" in ds.metadata.description



def test_a_version_folder_croissant_cannot_be_written_to_keeps_the_card(version, capsys):
    vdir, _seqs = version
    (vdir / "croissant.json").mkdir()            # in the way (even root cannot replace it)
    assert main(["card", str(vdir), "--out", str(vdir.parent / "card.md")]) == 1
    err = capsys.readouterr().err
    assert str(vdir) in err and "croissant.json and sequences.csv not written" in err
    assert "writable" in err and "croissant.json" in err
    assert (vdir.parent / "card.md").read_text() == render_card(vdir)
    assert (vdir / "croissant.json").is_dir() and not any((vdir / "croissant.json").iterdir())
    assert not [p for p in vdir.iterdir() if p.name.startswith(".croissant")]   # no temp left


def test_croissant_leaves_out_a_pack_that_is_out_of_date(version):
    vdir, seqs = version
    write_pack(vdir)
    man = json.loads((vdir / "manifest.json").read_text())
    man["stages"]["debias"]["sequences"].pop("S01_A02_R01")     # the manifest moved on
    (vdir / "manifest.json").write_text(json.dumps(man))
    assert main(["card", str(vdir), "--out", str(vdir.parent / "card.md")]) == 0
    raw = json.loads((vdir / "croissant.json").read_text())
    assert "packs/debias.pack" not in {n["@id"] for n in raw["distribution"]}
    assert "Not listed: packs/debias.pack (out of date" in raw["description"]
    assert "mhad_ext pack" in raw["description"]
    assert len(list(load_croissant(vdir).records("sequences"))) == len(seqs) - 1
