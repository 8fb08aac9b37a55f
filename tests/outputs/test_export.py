"""`mhad_ext export`: every format read back by the reader its users use.

TRC through a parser written here that follows OpenSim's TRCFileAdapter::extendRead and
FileAdapter::tokenize (OpenSim 4: tab-delimited, empty fields kept, a final empty field dropped,
a row must have 2 + 3 × NumMarkers fields, empty → NaN) and the way Pose2Sim's read_trc does it
(pandas); C3D through ezc3d; CSV and Parquet through pandas and pyarrow; npz through numpy
without pickle. Values to 1e-3 mm, NaN where missing, names and rate kept.
"""
from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pandas as pd
import pytest
from helpers import make_seq, shared_data, write_dataset
from opensim_tools import read_trc_with_opensim, write_trc_with_opensim

from mhad_ext.cli import main
from mhad_ext.core.errors import ConfigError
from mhad_ext.core.sequence import Sequence
from mhad_ext.core.skeletons import MHAD16, MHAD_BVH
from mhad_ext.outputs import export as ex
from mhad_ext.outputs.export import Track, trc_header, write_trc
from mhad_ext.shards.dataset import open_dataset

TOL_MM = 1e-3
IDS = ("S01_A01_R01", "S02_A03_R01")


def _with_gaps(seq, field="positions"):
    """Force missing samples where OpenSim and C3D are most fragile: the last marker of a frame,
    the first marker, and a whole frame."""
    mask_key = "mask" if field == seq.primary else f"{field}_mask"
    x, m = seq.arrays[field], seq.arrays[mask_key]
    for t, j in ((3, -1), (4, 0), (4, -1)):
        x[t, j], m[t, j] = np.nan, False
    x[7], m[7] = np.nan, False
    return seq


def kinect_clock(seq, seed):
    """Time stamps as the Kinect's: on the capture's clock (starting at 823.02 s, as the first
    sequence of the real release), steps of 29.2-37.9 ms around the nominal 1/30 s."""
    steps = np.random.default_rng(seed).uniform(0.0292, 0.0379, seq.n_frames - 1)
    seq.arrays["time_s"] = 823.02 + np.concatenate([[0.0], np.cumsum(steps)])
    return seq


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    seqs = [kinect_clock(_with_gaps(_with_gaps(make_seq(i, frames=40 + 5 * k, seed=k)),
                                    "reference"), k) for k, i in enumerate(IDS)]
    return write_dataset(tmp_path_factory.mktemp("ds") / "v", seqs)


def export(dataset, tmp_path, fmt, *fields, options=()):
    out = tmp_path / "_".join((fmt,) + tuple(o.strip("-") for o in options))
    args = ["export", str(dataset), "--format", fmt, "--out", str(out), *options]
    for f in fields:
        args += ["--field", f]
    assert main(args) == 0
    return out


def expected(dataset, seq_id, field="positions"):
    seq = open_dataset(dataset)[seq_id]
    name = seq.primary if field == "positions" else field
    return seq, seq.arrays[name], seq.mask_of(name)


# --- an OpenSim-faithful TRC reader --------------------------------------------------------
META_KEYS = ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
             "OrigDataStartFrame", "OrigNumFrames"]


def opensim_tokenize(line: str) -> list[str]:
    """FileAdapter::tokenize(line, "\\t\\r"): every delimiter ends a token (empty ones kept);
    what follows the last delimiter is a token only when it is not empty."""
    tokens = line.split("\t")
    if tokens[-1] == "":
        tokens.pop()
    return [t.strip() for t in tokens]


def read_trc_opensim(path):
    """TRCFileAdapter::extendRead: header checks, then rows until an empty line."""
    lines = iter(path.read_text().split("\n"))

    def next_line():
        line = next(lines, None)
        if line is None:
            return []
        tokens = opensim_tokenize(line.rstrip("\r"))
        return tokens if tokens else []

    header = next(lines).replace("\r", "").split()
    assert header[0] == "PathFileType"
    keys = [k for k in next_line() if k]
    assert keys == META_KEYS
    values = [v for v in next_line() if v]
    assert len(values) == len(keys)
    meta = dict(zip(keys, values))
    n = int(meta["NumMarkers"])
    labels = [v for v in next_line() if v]
    assert len(labels) == n + 2 and labels[:2] == ["Frame#", "Time"]
    xyz = [v for v in next_line() if v]
    for i in range(1, n + 1):
        assert xyz[3 * (i - 1): 3 * i] == [f"X{i}", f"Y{i}", f"Z{i}"]
    row = next_line()
    while row and not row[0]:           # blank lines between header and data
        row = next_line()
    frames, times, data = [], [], []
    while row:
        assert len(row) == 2 + 3 * n, f"RowLengthMismatch: {len(row)} != {2 + 3 * n}"
        frames.append(int(row[0]))
        times.append(float(row[1]))
        values = []
        for c in range(2, 2 + 3 * n, 3):
            cell = row[c:c + 3]
            values.append([np.nan] * 3 if any(v == "" for v in cell) else [float(v)
                                                                            for v in cell])
        data.append(values)
        row = next_line()
    return {"meta": meta, "names": labels[2:], "frames": np.array(frames),
            "time_s": np.array(times), "xyz": np.array(data, dtype=float).reshape(-1, n, 3)}


def read_trc_pose2sim(path):
    """As Pose2Sim's common.read_trc: marker names from line 4, data with pandas."""
    with open(path) as f:
        header = [next(f) for _ in range(5)]
    markers = [m.strip() for m in header[3].split("\t")[2::3] if m.strip()]
    df = pd.read_csv(path, sep="\t", skiprows=4, encoding="utf-8")
    frames, times = df.iloc[:, 0], df.iloc[:, 1]
    q = df.drop(df.columns[[0, 1]], axis=1)
    q = q.loc[:, ~q.columns.str.startswith("Unnamed")]
    return markers, frames.to_numpy(), times.to_numpy(), q.to_numpy().reshape(len(df), -1, 3)


def test_trc_round_trips_through_opensims_reader(dataset, tmp_path):
    out = export(dataset, tmp_path, "trc", "positions", "reference")
    for seq_id in IDS:
        for field in ("positions", "reference"):
            seq, x, m = expected(dataset, seq_id, field)
            r = read_trc_opensim(out / field / f"{seq_id}.trc")
            assert r["names"] == list(seq.joint_names)
            assert float(r["meta"]["DataRate"]) == seq.fps == 30.0
            assert r["meta"]["Units"] == "mm" and int(r["meta"]["NumFrames"]) == seq.n_frames
            np.testing.assert_array_equal(r["frames"], np.arange(1, seq.n_frames + 1))
            np.testing.assert_allclose(r["time_s"], seq.time_s - seq.time_s[0], rtol=0,
                                       atol=1e-12)
            np.testing.assert_array_equal(np.isnan(r["xyz"]).any(-1), ~m)
            np.testing.assert_allclose(r["xyz"][m], x[m], rtol=0, atol=TOL_MM)
            assert not m[3, -1] and not m[7].any()        # the fragile cases are in the data


def test_trc_reads_the_pose2sim_way(dataset, tmp_path):
    out = export(dataset, tmp_path, "trc")
    seq, x, m = expected(dataset, IDS[1])
    markers, frames, times, xyz = read_trc_pose2sim(out / "positions" / f"{IDS[1]}.trc")
    assert markers == list(seq.joint_names)
    np.testing.assert_array_equal(frames, np.arange(1, seq.n_frames + 1))
    np.testing.assert_allclose(times, seq.time_s - seq.time_s[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.isnan(xyz).any(-1), ~m)
    np.testing.assert_allclose(xyz[m], x[m], rtol=0, atol=TOL_MM)


def test_trc_layout_is_the_real_pose2sim_files(tmp_path):
    real = shared_data("ecosystem", "pose2sim_Balancing_for_IK.trc")
    lines = real.read_text().split("\n")
    markers = [m for m in lines[3].split("\t")[2:] if m]
    mine = trc_header("Demo_0-100.trc", 60, 100, markers, units="m", orig_start_frame=0)
    assert mine[:3] == lines[:3]                 # byte for byte, tabs included
    # OpenSim's trailing tab (see mhad_ext.outputs.export) on the header rows as on the data rows:
    # Pose2Sim's rows have 2 + 3 x 21 = 65 fields on lines 4, 5 and the data; ours one more each
    assert mine[3] == lines[3] + "\t" and mine[4] == lines[4] + "\t"
    assert {len(lines[i].split("\t")) for i in (3, 4, 5)} == {65}
    r = read_trc_opensim(real)                   # the parser reads the real file too
    assert r["names"] == markers and len(markers) == 21 and r["xyz"].shape == (100, 21, 3)
    assert r["meta"]["DataRate"] == "60" and r["meta"]["Units"] == "m"
    # and a TRC of ours with the real file's names has the same rows, field for field
    xyz = r["xyz"].astype(np.float32) * 1000
    track = Track(xyz, np.isfinite(xyz).all(-1), r["time_s"], markers, 60.0)
    ours = write_trc(tmp_path / "Demo_0-100.trc", track).read_text().split("\n")
    assert [len(s.split("\t")) for s in ours[3:105]] == \
        [len(s.split("\t")) + 1 for s in lines[3:105]]
    assert [s.split("\t")[0] for s in ours[5:105]] == [s.split("\t")[0] for s in lines[5:105]]


def test_trc_without_the_trailing_tab_would_break_opensim(tmp_path):
    """Why rows end with a tab: the same file without it loses a missing last marker."""
    x = np.ones((2, 2, 3), np.float32)
    x[1, 1] = np.nan
    path = write_trc(tmp_path / "a.trc", Track(x, np.isfinite(x).all(-1), [0.0, 0.1],
                                               ["LHip", "RHip"], 10.0))
    assert np.isnan(read_trc_opensim(path)["xyz"][1, 1]).all()
    stripped = tmp_path / "b.trc"
    stripped.write_text("\n".join(s[:-1] if s.endswith("\t") and k >= 4 else s
                                  for k, s in enumerate(path.read_text().split("\n"))))
    with pytest.raises(AssertionError, match="RowLengthMismatch"):
        read_trc_opensim(stripped)


def read_trc_pandas_header(path, seq):
    """pandas with line 4 as the header (issue 24): each marker's X/Y/Z under its name and the
    two unnamed columns after it. Returns the Time column and (T, J, 3) coordinates."""
    df = pd.read_csv(path, sep="\t", header=3, skiprows=[4])
    cols = list(df.columns)
    xyz = np.stack([df.iloc[:, cols.index(n):cols.index(n) + 3].to_numpy(float)
                    for n in seq.joint_names], axis=1)
    return df, df["Time"].to_numpy(), xyz


def test_trc_header_line_names_the_columns_pandas_reads(dataset, tmp_path):
    """Line 4 has as many fields as line 5 and the rows, so a reader that takes it as the
    header gets Time under Time and each marker's X, Y, Z under the marker (on main, Time held
    MidHip's X)."""
    out = export(dataset, tmp_path, "trc", "positions")
    for seq_id in IDS:
        seq, x, m = expected(dataset, seq_id)
        path = out / "positions" / f"{seq_id}.trc"
        lines = path.read_text().split("\n")
        assert {len(lines[i].split("\t")) for i in range(3, 3 + 2 + seq.n_frames)} == \
            {2 + 3 * seq.n_joints + 1}
        df, time, xyz = read_trc_pandas_header(path, seq)
        assert list(df.columns[:2]) == ["Frame#", "Time"] and len(df) == seq.n_frames
        np.testing.assert_allclose(time, seq.time_s - seq.time_s[0], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.isnan(xyz).any(-1), ~m)
        np.testing.assert_allclose(xyz[m], x[m], rtol=0, atol=TOL_MM)


@pytest.mark.slow
def test_trc_header_is_opensims_and_opensim_reads_the_file(dataset, tmp_path):
    """OpenSim's own TRC writer lays out lines 4 and 5 as we do, byte for byte, and OpenSim's
    reader gets our markers, times (from 0), units, gaps and start time."""
    theirs = write_trc_with_opensim(tmp_path / "opensim.trc", MHAD16.joint_names).split("\n")
    mine = trc_header("x.trc", 30, 1, MHAD16.joint_names)
    assert mine[3:5] == theirs[3:5]

    out = export(dataset, tmp_path, "trc", "positions")
    for seq_id in IDS:
        seq, x, m = expected(dataset, seq_id)
        t = read_trc_with_opensim(out / "positions" / f"{seq_id}.trc")
        assert t["labels"] == list(seq.joint_names) and t["meta"]["Units"] == "mm"
        np.testing.assert_allclose(t["time_s"], seq.time_s - seq.time_s[0], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.isnan(t["xyz"]).any(-1), ~m)
        np.testing.assert_allclose(t["xyz"][m], x[m], rtol=0, atol=TOL_MM)
        assert t["meta"]["header"].split("\t")[-1] == f"start_time_s={float(seq.time_s[0])!r}"


# --- C3D ------------------------------------------------------------------------------------
def test_c3d_round_trips_through_ezc3d(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    out = export(dataset, tmp_path, "c3d", "positions", "reference")
    for seq_id in IDS:
        for field in ("positions", "reference"):
            seq, x, m = expected(dataset, seq_id, field)
            c = ezc3d.c3d(str(out / field / f"{seq_id}.c3d"))
            point = c["parameters"]["POINT"]
            assert point["LABELS"]["value"] == list(seq.joint_names)
            assert point["UNITS"]["value"] == ["mm"]
            assert abs(point["RATE"]["value"][0] - seq.fps) < 1e-4
            assert abs(c["header"]["points"]["frame_rate"] - seq.fps) < 1e-4
            pts = np.transpose(c["data"]["points"][:3], (2, 1, 0))       # (T, J, 3)
            res = c["data"]["meta_points"]["residuals"][0].T              # (T, J)
            assert pts.shape == x.shape
            np.testing.assert_array_equal(res < 0, ~m)
            np.testing.assert_array_equal(res[~m], -1.0)
            np.testing.assert_array_equal(np.isnan(pts).any(-1), ~m)
            np.testing.assert_allclose(pts[m], x[m], rtol=0, atol=TOL_MM)
            mh = c["parameters"]["MHAD_EXT"]
            assert mh["FIELD"]["value"] == [field] and mh["SEQUENCE"]["value"] == [seq_id]
            assert mh["DATASET"]["value"] == ["mhad_extended"]


def test_c3d_stores_missing_points_as_c3d_requires(dataset, tmp_path):
    """On disk a missing point is zero coordinates and residual -1 (float storage)."""
    ezc3d = pytest.importorskip("ezc3d")
    out = export(dataset, tmp_path, "c3d")
    path = out / "positions" / f"{IDS[0]}.c3d"
    c = ezc3d.c3d(str(path))
    point = c["parameters"]["POINT"]
    assert point["SCALE"]["value"][0] < 0            # float storage
    start = (int(point["DATA_START"]["value"][0]) - 1) * 512
    seq, x, m = expected(dataset, IDS[0])
    t, j = m.shape
    raw = np.frombuffer(path.read_bytes()[start:start + t * j * 16], "<f4").reshape(t, j, 4)
    assert np.all(raw[~m][:, :3] == 0) and np.all(raw[~m][:, 3] == -1)
    assert np.all(raw[m][:, 3] >= 0) and np.isfinite(raw[m]).all()
    np.testing.assert_array_equal(raw[m][:, :3], x[m])


def test_c3d_point_parameters_follow_a_vicon_file(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    vicon = ezc3d.c3d(str(shared_data("ecosystem", "ezc3d_Vicon.c3d")))
    ours = ezc3d.c3d(str(export(dataset, tmp_path, "c3d") / "positions" / f"{IDS[0]}.c3d"))
    v, o = vicon["parameters"]["POINT"], ours["parameters"]["POINT"]
    wanted = set(v) - {"__METADATA__", "MOVIE_DELAY", "MOVIE_ID"}
    assert wanted <= set(o), f"missing POINT parameters {sorted(wanted - set(o))}"
    for key in wanted:
        assert o[key]["type"] == v[key]["type"], key
    assert o["UNITS"]["value"] == v["UNITS"]["value"] == ["mm"]
    assert (vicon["parameters"]["MANUFACTURER"].keys() - {"__METADATA__"}) <= \
        set(ours["parameters"]["MANUFACTURER"])


# --- CSV / Parquet / npz --------------------------------------------------------------------
def test_csv_and_parquet_are_the_long_format_with_the_mask(dataset, tmp_path):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    csv_out = export(dataset, tmp_path, "csv", "reference")
    pq_out = export(dataset, tmp_path, "parquet", "reference")
    ds = open_dataset(dataset)
    for seq_id in IDS:
        want = ds.filter(ids=[seq_id]).to_dataframe("reference")
        t0 = ds[seq_id].time_s[0]
        assert t0 > 800                       # the clock of the capture, not 0
        want["time_s"] -= t0                  # every file's time starts at the first frame
        back = pd.read_parquet(pq_out / "reference" / f"{seq_id}.parquet")
        pd.testing.assert_frame_equal(back, want)                 # NaN, categories, dtypes
        table = pq.read_table(pq_out / "reference" / f"{seq_id}.parquet")
        meta = json.loads(table.schema.metadata[b"mhad_ext"])
        assert meta["units"] == {"x": "mm", "y": "mm", "z": "mm", "time_s": "s"}
        assert meta["fps"] == 30.0 and meta["joint_names"] == list(ds[seq_id].joint_names)
        assert meta["field"] == "reference" and meta["stage"] == "debias"
        assert meta["start_time_s"] == t0
        assert table.schema.field("x").metadata == {b"units": b"mm"}
        assert table.schema.field("valid").type == pa.bool_()

        got = pd.read_csv(csv_out / "reference" / f"{seq_id}.csv")
        assert list(got.columns) == list(want.columns)
        assert (got["sequence"] == seq_id).all()
        assert list(got["joint"]) == list(want["joint"].astype(str))
        np.testing.assert_array_equal(got["frame"], want["frame"])
        np.testing.assert_array_equal(got["valid"], want["valid"])
        np.testing.assert_allclose(got["time_s"], want["time_s"], rtol=0, atol=1e-12)
        for c in "xyz":
            np.testing.assert_array_equal(got[c].isna(), ~want["valid"])
            np.testing.assert_allclose(got[c], want[c], rtol=0, atol=TOL_MM)


def test_npz_loads_without_pickle(dataset, tmp_path):
    out = export(dataset, tmp_path, "npz", "positions")
    seq, x, m = expected(dataset, IDS[0])
    with np.load(out / "positions" / f"{IDS[0]}.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["positions"], x)           # NaN where missing
        np.testing.assert_array_equal(z["mask"], m)
        np.testing.assert_array_equal(z["time_s"], seq.time_s - seq.time_s[0])
        assert float(z["start_time_s"]) == seq.time_s[0] > 800
        assert list(z["joint_names"]) == list(seq.joint_names)
        assert tuple(z["parents"]) == seq.parents
        assert float(z["fps"]) == 30.0 and str(z["units"]) == "mm"
        assert str(z["sequence"]) == IDS[0] and str(z["stage"]) == "debias"
        assert z["positions"].dtype == np.float32 and z["joint_names"].dtype.kind == "U"


# --- the command ----------------------------------------------------------------------------
def test_index_lists_every_file_with_its_provenance(dataset, tmp_path):
    out = export(dataset, tmp_path, "npz", "positions,reference")
    with open(out / "index.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["sequence"], r["field"]) for r in rows] == \
        [(i, f) for i in IDS for f in ("positions", "reference")]
    for r in rows:
        assert (out / r["file"]).is_file() and r["file"] == f"{r['field']}/{r['sequence']}.npz"
        assert (r["units"], r["fps"], r["joints"], r["format"]) == ("mm", "30", "16", "npz")
        assert (r["dataset"], r["version"], r["stage"]) == ("mhad_extended", "0.1.0", "debias")
    assert int(rows[0]["frames"]) == 40 and int(rows[2]["frames"]) == 45
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]     # atomic writes


def test_a_field_the_dataset_lacks_names_the_fields_it_has(dataset, tmp_path, capsys):
    out = tmp_path / "x"
    rc = main(["export", str(dataset), "--format", "csv", "--field", "enh_brace", "--out",
               str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert str(dataset) in err and "'enh_brace'" in err
    assert "it has positions, reference" in err and "--field reference" in err
    assert not out.exists()                     # nothing written before the check


def test_missing_optional_package_says_how_to_install(dataset, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ezc3d", None)
    rc = main(["export", str(dataset), "--format", "c3d", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "ezc3d" in err and 'pip install "mhad-ext[export]"' in err


def test_unknown_format_is_a_usage_error(dataset, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["export", str(dataset), "--format", "xlsx", "--out", str(tmp_path)])
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err


# --- the OpenSim-ready options (issue 24 §2) -----------------------------------------------
BODY25_NAMES = ["CHip", "LHip", "LKnee", "LAnkle", "LBigToe", "RHip", "RKnee", "RAnkle",
                "RBigToe", "Neck", "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow",
                "RWrist"]       # MHAD16's order, in the names of Pose2Sim's Markers_Body25.xml


def test_units_m_scale_every_format_and_say_so(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    seq, x, m = expected(dataset, IDS[0])
    want_m = x.astype(np.float64) / 1000
    trc = export(dataset, tmp_path, "trc", options=["--units", "m"])
    path = trc / "positions" / f"{IDS[0]}.trc"
    assert path.read_text().split("\n")[2].split("\t")[4] == "m"       # the Units key
    _, _, xyz = read_trc_pandas_header(path, seq)
    np.testing.assert_allclose(xyz[m], want_m[m], rtol=0, atol=TOL_MM / 1000)
    c = ezc3d.c3d(str(export(dataset, tmp_path, "c3d", options=["--units", "m"])
                      / "positions" / f"{IDS[0]}.c3d"))
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["m"]
    pts = np.transpose(c["data"]["points"][:3], (2, 1, 0))
    np.testing.assert_allclose(pts[m], want_m[m], rtol=0, atol=TOL_MM / 1000)
    out = export(dataset, tmp_path, "csv", options=["--units", "m"])
    got = pd.read_csv(out / "positions" / f"{IDS[0]}.csv")
    np.testing.assert_allclose(got["x"].to_numpy().reshape(m.shape)[m], want_m[..., 0][m],
                               rtol=0, atol=TOL_MM / 1000)
    with open(out / "index.csv") as f:
        assert {r["units"] for r in csv.DictReader(f)} == {"m"}
    assert {e["units"]["positions"] for e in json.loads((out / "index.json").read_text())
            ["files"]} == {"m"}


def test_marker_names_body25_are_pose2sims_model_markers(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    seq, x, m = expected(dataset, IDS[0])
    assert seq.joint_names == MHAD16.joint_names
    out = export(dataset, tmp_path, "trc", options=["--marker-names", "body25"])
    path = out / "positions" / f"{IDS[0]}.trc"
    markers, _, _, xyz = read_trc_pose2sim(path)
    assert markers == BODY25_NAMES
    np.testing.assert_allclose(xyz[m], x[m], rtol=0, atol=TOL_MM)      # the same columns
    c3d = export(dataset, tmp_path, "c3d", options=["--marker-names", "body25"])
    c = ezc3d.c3d(str(c3d / "positions" / f"{IDS[0]}.c3d"))
    assert c["parameters"]["POINT"]["LABELS"]["value"] == BODY25_NAMES
    import importlib.util
    if importlib.util.find_spec("Pose2Sim") is not None:     # the model's own marker set
        import xml.etree.ElementTree as ET
        from pathlib import Path

        xml = Path(importlib.util.find_spec("Pose2Sim").origin).parent / \
            "OpenSim_Setup" / "Markers_Body25.xml"
        model = {e.get("name") for e in ET.parse(xml).iter("Marker")}
        assert set(BODY25_NAMES) <= model and not set(MHAD16.joint_names) <= model


def test_start_time_is_stored_in_every_format(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    seq, x, m = expected(dataset, IDS[1])
    t0 = float(seq.time_s[0])
    c = ezc3d.c3d(str(export(dataset, tmp_path, "c3d") / "positions" / f"{IDS[1]}.c3d"))
    trial = c["parameters"]["TRIAL"]
    assert list(trial["ACTUAL_START_FIELD"]["value"]) == [1, 0]      # Vicon's two int words
    assert list(trial["ACTUAL_END_FIELD"]["value"]) == [seq.n_frames, 0]
    assert trial["ACTUAL_START_FIELD"]["type"] == 2                   # INT, as Vicon's
    assert abs(c["parameters"]["MHAD_EXT"]["START_TIME_S"]["value"][0] - t0) < 1e-4   # float32
    trc = export(dataset, tmp_path, "trc") / "positions" / f"{IDS[1]}.trc"
    assert trc.read_text().split("\n")[0].split("\t")[-1] == f"start_time_s={t0!r}"
    for fmt in ("csv", "npz"):
        out = export(dataset, tmp_path, fmt)
        with open(out / "index.csv") as f:
            rows = {r["sequence"]: r for r in csv.DictReader(f)}
        assert float(rows[IDS[1]]["start_time_s"]) == t0
        side = {e["sequence"]: e for e in json.loads((out / "index.json").read_text())["files"]}
        assert side[IDS[1]]["start_time_s"] == t0
    got = pd.read_csv(out.parent / "csv" / "positions" / f"{IDS[1]}.csv")
    assert got["time_s"].iloc[0] == 0.0


def test_uniform_resample_follows_a_formula_and_the_gap_rule():
    """A linear motion sampled at irregular stamps is recovered exactly on the uniform clock;
    a run of at most max_gap_s · fps missing frames is bridged, a longer one is not, nor the
    ends."""
    rng = np.random.default_rng(3)
    t = 100.0 + np.concatenate([[0], np.cumsum(rng.uniform(0.029, 0.038, 299))])
    x = np.zeros((300, 4, 3))
    for j in range(4):
        x[:, j] = 5.0 * (j + 1) + np.array([1.0, -2.0, 0.5]) * (t[:, None] - 100.0) * 1000
    valid = np.ones((300, 4), bool)
    valid[100:115, 1] = False            # 15 missing frames = 0.5 s at 30 Hz: bridged
    valid[100:116, 2] = False            # 16: not bridged
    valid[:3, 3] = valid[-3:, 3] = False  # the ends: never extrapolated
    grid, out, ok = ex.uniform_resample(t, x, valid, 30.0, 30.0, 0.5)
    np.testing.assert_allclose(grid, 100.0 + np.arange(grid.size) / 30, rtol=0, atol=1e-9)
    assert grid[-1] <= t[-1] < grid[-1] + 1 / 30
    truth = 5.0 * (np.arange(4) + 1)[None, :, None] + \
        np.array([1.0, -2.0, 0.5]) * (grid[:, None, None] - 100.0) * 1000
    np.testing.assert_allclose(out[ok], truth[ok], rtol=0, atol=1e-3)
    assert ok[:, 0].all() and ok[:, 1].all()
    hole = (grid > t[99]) & (grid < t[116])
    assert not ok[hole, 2].any() and ok[~hole, 2].all()
    assert not ok[grid < t[3], 3].any() and not ok[grid > t[-4], 3].any()
    assert ok[(grid >= t[3]) & (grid <= t[-4]), 3].all()
    _, _, ok_all = ex.uniform_resample(t, x, valid, 30.0, 30.0, None)   # None: every gap
    assert ok_all[:, 2].all()
    assert np.isnan(out[~ok]).all()


def test_resample_writes_a_uniform_clock_in_trc_and_c3d(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    seq, x, m = expected(dataset, IDS[0])
    steps = np.diff(seq.time_s)
    assert steps.max() - steps.min() > 0.005                       # irregular to begin with
    out = export(dataset, tmp_path, "trc", options=["--resample", "30"])
    df, time, xyz = read_trc_pandas_header(out / "positions" / f"{IDS[0]}.trc", seq)
    n = int(np.floor((seq.time_s[-1] - seq.time_s[0]) * 30 + 1e-9)) + 1
    np.testing.assert_allclose(time, np.arange(n) / 30, rtol=0, atol=1e-12)
    # each instant between source samples i and i + 1 that are both valid: their weighted mean
    grid = seq.time_s[0] + np.arange(n) / 30
    i = np.clip(np.searchsorted(seq.time_s, grid, side="right") - 1, 0, seq.n_frames - 2)
    w = ((grid - seq.time_s[i]) / (seq.time_s[i + 1] - seq.time_s[i]))[:, None, None]
    want = x[i] * (1 - w) + x[i + 1] * w
    both = m[i] & m[i + 1]
    np.testing.assert_allclose(xyz[both], want[both], rtol=0, atol=TOL_MM)
    assert both.sum() > 0.7 * both.size
    # frame 7 is missing whole: a one-frame gap, bridged between frames 6 and 8
    assert not m[7].any()
    k = np.flatnonzero((grid > seq.time_s[7]) & (grid < seq.time_s[8]))[0]
    w78 = (grid[k] - seq.time_s[6]) / (seq.time_s[8] - seq.time_s[6])
    j = np.flatnonzero(m[6] & m[8])
    np.testing.assert_allclose(xyz[k, j], x[6, j] * (1 - w78) + x[8, j] * w78, rtol=0,
                               atol=TOL_MM)
    side = json.loads((out / "index.json").read_text())["files"][0]
    assert side["resampled_hz"] == 30.0 and side["max_gap_s"] == "0.5"
    assert side["max_clock_deviation_s"] < 1e-9
    c = ezc3d.c3d(str(export(dataset, tmp_path, "c3d", options=["--resample", "30"])
                      / "positions" / f"{IDS[0]}.c3d"))
    assert c["data"]["points"].shape[2] == n
    raw = json.loads((export(dataset, tmp_path, "c3d") / "index.json").read_text())["files"][0]
    assert raw["max_clock_deviation_s"] > 0.01          # what a rate-only reader is off by


def test_combine_writes_both_skeletons_with_prefixed_names(dataset, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    seq, x, m = expected(dataset, IDS[0])
    _, r, rm = expected(dataset, IDS[0], "reference")
    names = [f"{f}:{n}" for f in ("positions", "reference") for n in BODY25_NAMES]
    out = export(dataset, tmp_path, "trc", "positions,reference",
                 options=["--combine", "--marker-names", "body25"])
    path = out / "positions+reference" / f"{IDS[0]}.trc"
    markers, _, _, xyz = read_trc_pose2sim(path)
    assert markers == names
    both, both_m = np.concatenate([x, r], 1), np.concatenate([m, rm], 1)
    np.testing.assert_array_equal(np.isnan(xyz).any(-1), ~both_m)
    np.testing.assert_allclose(xyz[both_m], both[both_m], rtol=0, atol=TOL_MM)
    c3d = export(dataset, tmp_path, "c3d", "positions,reference", options=["--combine"])
    c = ezc3d.c3d(str(c3d / "positions+reference" / f"{IDS[0]}.c3d"))
    assert c["parameters"]["POINT"]["LABELS"]["value"] == \
        [f"{f}:{n}" for f in ("positions", "reference") for n in MHAD16.joint_names]
    subjects = c["parameters"]["SUBJECTS"]
    assert subjects["LABEL_PREFIXES"]["value"] == ["positions:", "reference:"]
    assert list(subjects["USES_PREFIXES"]["value"]) == [1]
    side = json.loads((c3d / "index.json").read_text())["files"][0]
    assert side["parents"] == list(MHAD16.parents) + [p + 16 if p >= 0 else -1
                                                      for p in MHAD16.parents]


def test_combine_refuses_tracks_on_different_clocks():
    a = Track(np.zeros((3, 1, 3), np.float32), np.ones((3, 1), bool), [0, 0.1, 0.2], ["A"],
              10.0, (-1,), {"field": "positions", "sequence": "s"})
    b = Track(np.zeros((4, 1, 3), np.float32), np.ones((4, 1), bool), [0, .05, .1, .15], ["A"],
              20.0, (-1,), {"field": "markers", "sequence": "s"})
    with pytest.raises(ConfigError, match="different time stamps") as e:
        ex.combine_tracks([a, b])
    assert "--resample" in str(e.value)


def mocap_seq(seq_id="S01_A01_R01", frames=60, seed=0):
    """A mocap-stage sequence: the 35 BVH positions and the 43 optical markers at 480 Hz, some
    occluded, on the capture's clock."""
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 300, (frames, 35, 3)).astype(np.float32)
    markers = rng.normal(0, 300, (frames, 43, 3)).astype(np.float32)
    mmask = rng.random((frames, 43)) > 0.1
    markers[~mmask] = np.nan
    return Sequence(seq_id, {"time_s": 823.0 + np.arange(frames) / 480.0, "positions": pos,
                             "mask": np.ones((frames, 35), bool), "markers": markers,
                             "markers_mask": mmask}, MHAD_BVH.joint_names, MHAD_BVH.parents,
                    480.0, source="test", array_units={"markers": "mm", "markers_mask": "bool"})


def test_the_optical_markers_export_at_their_own_rate_with_stable_labels(tmp_path):
    root = write_dataset(tmp_path / "mocap", [mocap_seq()], stage="mocap")
    seq = open_dataset(root)["S01_A01_R01"]
    x, m = seq.arrays["markers"], seq.arrays["markers_mask"]
    labels = [f"M{i:02d}" for i in range(1, 44)]
    out = export(root, tmp_path, "trc", "markers", options=["--stage", "mocap"])
    r = read_trc_opensim(out / "markers" / "S01_A01_R01.trc")
    assert r["names"] == labels and r["meta"]["DataRate"] == "480"
    np.testing.assert_allclose(r["time_s"], np.arange(60) / 480, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.isnan(r["xyz"]).any(-1), ~m)
    np.testing.assert_allclose(r["xyz"][m], x[m], rtol=0, atol=TOL_MM)
    side = json.loads((out / "index.json").read_text())["files"][0]
    assert side["marker_names"] == labels and side["parents"] == [-1] * 43
    assert side["source_stage"] == "mocap" and side["fps"] == 480.0
    both = export(root, tmp_path, "csv", "positions,markers", options=["--stage", "mocap"])
    got = pd.read_csv(both / "markers" / "S01_A01_R01.csv")
    assert list(got["joint"][:43]) == labels


def test_sidecar_describes_every_file(dataset, tmp_path):
    out = export(dataset, tmp_path, "csv", "positions,reference", options=["--units", "m"])
    side = json.loads((out / "index.json").read_text())
    assert "first frame" in side["time_convention"]
    with open(out / "index.csv") as f:
        files = [r["file"] for r in csv.DictReader(f)]
    assert [e["file"] for e in side["files"]] == files
    ds = open_dataset(dataset)
    for e in side["files"]:
        seq = ds[e["sequence"]]
        assert (out / e["file"]).is_file()
        assert e["axes"] == seq.axes and e["up_axis"] == "+Y"
        assert e["parents"] == list(seq.parents) and e["marker_names"] == list(seq.joint_names)
        assert e["start_time_s"] == seq.time_s[0] and e["source_stage"] == "debias"
        assert e["units"] == {"positions": "m", "time_s": "s", "start_time_s": "s", "fps": "Hz"}
        assert e["first_frame_number"] == 0 and e["fps"] == 30.0
        assert (e["dataset"], e["version"]) == ("mhad_extended", "0.1.0")


@pytest.mark.parametrize("options, says", [
    (["--format", "csv", "--field", "positions,reference", "--combine"], "--format trc"),
    (["--format", "trc", "--combine"], "--field positions,reference --combine"),
    (["--format", "trc", "--resample", "0"], "--resample 30"),
    (["--format", "trc", "--resample", "30", "--max-gap-s", "-1"], "--max-gap-s 0.5"),
])
def test_option_misuse_names_the_fix_and_writes_nothing(dataset, tmp_path, capsys, options,
                                                         says):
    out = tmp_path / "x"
    assert main(["export", str(dataset), "--out", str(out), *options]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()
