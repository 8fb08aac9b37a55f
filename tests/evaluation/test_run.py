"""The evaluate stage and command: methods, scores, report files, skipped methods."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
from helpers import dask_tasks_done, noisy_dataset

from mhad_ext.cli import main
from mhad_ext.core.errors import ShardError
from mhad_ext.core.sequence import Sequence
from mhad_ext.core.skeletons import MHAD16
from mhad_ext.evaluation import Scored, evaluate_dataset, render_report, score
from mhad_ext.methods import torch_import_error
from mhad_ext.shards.dataset import open_dataset


@pytest.mark.slow
def test_evaluate_command_writes_report_with_all_fields(tmp_path, capsys):
    ds = noisy_dataset(tmp_path / "v")
    assert main(["evaluate", str(ds), "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert "skipped ae: " in out and "kf-a" in out
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    for m in ("raw", "kf", "kf-rts", "tkf", "tkf-rts"):
        r = rep["methods"][m]
        for key in ("mpjpe_mm", "rmse_coord_mm", "bone_error_mm", "angle_error_deg",
                    "per_joint_mpjpe_mm"):
            assert key in r
        assert len(r["per_joint_mpjpe_mm"]) == 16
        assert rep["runtime"][m]["ms_per_frame"] > 0
    # white noise of 40 mm per axis: raw RMSE per coordinate ≈ 40, MPJPE ≈ 1.6 × 40
    assert rep["methods"]["raw"]["rmse_coord_mm"] == pytest.approx(40.0, rel=0.05)
    assert rep["methods"]["raw"]["mpjpe_mm"] == pytest.approx(40.0 * np.sqrt(8 / np.pi), rel=0.05)
    assert rep["methods"]["kf-rts"]["mpjpe_mm"] < 0.6 * rep["methods"]["raw"]["mpjpe_mm"]
    assert rep["methods"]["kf-rts"]["bone_error_mm"] < rep["methods"]["raw"]["bone_error_mm"]
    assert rep["condition"] == "mhad"
    md = (tmp_path / "rep" / "report.md").read_text()
    for table in ("Table 1", "Table 2", "Table 3", "Table 4", "Table 5", "Table 6"):
        assert table in md
    assert "| raw | " in md and "| 8.4 |" in md      # the paper's MHAD number beside ours
    for fig in ("per_joint_error.png", "trajectory.png", "skeletons.png"):
        assert (tmp_path / "rep" / "figures" / fig).read_bytes()[:4] == b"\x89PNG"


def test_metrics_only_use_samples_valid_in_both():
    rng = np.random.default_rng(3)
    ref = rng.normal(0, 100, (50, 16, 3))
    x = ref + 10.0
    out = ref + 10.0
    out[10:20] = ref[10:20] + 1000.0            # a wild stretch ...
    ref_mask = np.ones((50, 16), bool)
    ref_mask[10:20] = False                     # ... where the reference is missing
    item = Scored("S01_A01_R01", 30.0, x, np.ones((50, 16), bool), ref, ref_mask,
                  {"m": out}, {"m": 0.1})
    r = score([item], MHAD16)["m"]
    assert r["mpjpe_mm"] == pytest.approx(np.sqrt(300.0))
    assert r["coverage"] == pytest.approx(1.0)
    md = render_report({"m": r}, title="t", condition=None, skipped={"ae": "why"},
                       skeleton=MHAD16, n_sequences=1, n_frames=50)
    assert "| ae | skipped: why |" in md


def test_methods_scored_in_threads_score_as_one_by_one():
    """score() scores its methods in threads: each method's figures are those of one
    thread, whatever the count, and each is its own (a constant offset of k mm per method
    gives an MPJPE of k·√3 mm, the formula written here)."""
    rng = np.random.default_rng(4)
    ref = rng.normal(0, 300, (60, 16, 3))
    ok = np.ones((60, 16), bool)
    outputs = {f"m{k}": ref + k for k in range(1, 6)}
    items = [Scored(f"S01_A01_R0{i}", 30.0, ref + 1, ok, ref, ok,
                    {n: o + rng.normal(0, 1e-9, o.shape) * (i == 2) for n, o in outputs.items()},
                    {}) for i in (1, 2)]
    one = score(items, MHAD16, threads=1)
    for threads in (2, 5, None):
        assert json.dumps(score(items, MHAD16, threads=threads), sort_keys=True) == \
            json.dumps(one, sort_keys=True)
    assert list(one) == list(outputs)
    for k in range(1, 6):
        assert one[f"m{k}"]["mpjpe_mm"] == pytest.approx(k * np.sqrt(3.0), rel=1e-9)


def test_evaluate_needs_a_reference(tmp_path):
    ds = noisy_dataset(tmp_path / "v", n=1, reference=False)
    with pytest.raises(ShardError, match="no reference field"):
        evaluate_dataset(ds, out_dir=tmp_path / "rep")


@pytest.mark.slow
def test_evaluate_stage_in_the_build(default_build):
    result, lines = default_build
    text = "\n".join(lines) + "\n"
    assert "evaluate: done 6" in text and "skipped ae" in text
    vdir = result.version_dir
    assert result.report == vdir / "evaluation"
    seq = open_dataset(vdir)["S01_A02_R01"]
    assert {"enh_raw", "enh_kf", "enh_tkf-rts"} <= set(seq.position_fields)
    np.testing.assert_array_equal(np.isnan(seq.arrays["enh_kf"]).any(-1), ~seq.arrays["enh_kf_mask"])
    rep = json.loads((vdir / "evaluation" / "report.json").read_text())
    assert rep["n_sequences"] == 6 and "tkf-rts" in rep["methods"]
    assert "ae" in rep["skipped"]
    # the build recorded its synthetic input in the manifest; the report says so at the top
    # and compares nothing with the paper
    assert rep["synthetic"] is True and rep["input"]["kind"] == "synthetic"
    md = (vdir / "evaluation" / "report.md").read_text()
    assert "**The input of this dataset is synthetic**" in md.split("## Table 1")[0]
    assert "gap (MPJPE" not in md
    # and the time each method took, from the shards
    assert "time per method (as recorded when each shard was computed):" in text
    assert "\n  tkf-rts                6 " in text


def test_a_method_that_ran_on_some_sequences_only_is_reported_not_scored():
    from mhad_ext.evaluation import drop_partial

    rng = np.random.default_rng(3)
    ref = rng.normal(0, 300, (40, 16, 3))
    ok = np.ones((40, 16), bool)

    def item(name, outputs):
        return Scored(name, 30.0, ref + 10, ok, ref, ok, outputs, {k: 0.01 for k in outputs})

    items = [item("S01_A01_R01", {"raw": ref + 10, "ae": ref + 5}),
             item("S01_A01_R02", {"raw": ref + 10})]
    with pytest.raises(ValueError, match="drop_partial"):
        score(items, MHAD16)
    skipped = {"ae": "cannot run on this data: too short"}
    drop_partial(items, skipped)
    assert skipped["ae"] == ("ran on 1 of 2 sequences, so it is not scored; on the others: "
                             "cannot run on this data: too short")
    assert all(set(i.outputs) == {"raw"} for i in items)
    assert score(items, MHAD16)["raw"]["mpjpe_mm"] == pytest.approx(np.sqrt(300.0))


def test_sequences_enhanced_by_different_models_are_not_scored_as_one_method():
    from mhad_ext.evaluation import drop_mixed_models

    ref = np.zeros((10, 16, 3))
    ok = np.ones((10, 16), bool)
    items = [Scored(f"S01_A01_R0{k}", 30.0, ref, ok, ref, ok,
                    {"raw": ref, "tkf": ref, "ae": ref, "tkf-a": ref}, {}) for k in (1, 2)]
    skipped = {}
    drop_mixed_models(items, [{"ae": "aa"}, {"ae": "bb"}], skipped)
    assert set(skipped) == {"ae", "tkf-a"} and "2 different ae models" in skipped["ae"]
    assert all(set(i.outputs) == {"raw", "tkf"} for i in items)
    same = [Scored("S01_A01_R01", 30.0, ref, ok, ref, ok, {"ae": ref}, {})]
    drop_mixed_models(same, [{"ae": "aa"}], skipped := {})
    assert not skipped and "ae" in same[0].outputs


# --- issue 11 §3 and §5: honest reports, gaps, figures and progress ---------------------------

@pytest.mark.slow
def test_a_method_without_its_model_is_skipped_and_the_figures_draw_what_exists(tmp_path, capsys):
    ds = noisy_dataset(tmp_path / "v", n=2, frames=90)
    assert main(["evaluate", str(ds), "--methods", "ae", "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    # without PyTorch (a plain `make test`) the reason names that first
    why = r"(needs PyTorch: .+, then )?needs a trained ae model"
    assert re.search("skipped ae: " + why, out), out
    assert "time per method: no method ran" in out
    md = (tmp_path / "rep" / "report.md").read_text()
    assert re.search(r"\| ae \| skipped: " + why, md) and "No method produced" in md
    figures = tmp_path / "rep" / "figures"
    assert sorted(p.name for p in figures.iterdir()) == ["skeletons.png", "trajectory.png"]
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["methods"] == {} and rep["figures"]["skeletons.png"]["method"] is None


@pytest.mark.slow
def test_evaluate_to_a_file_shows_progress_and_the_time_per_method_without_carriage_returns(
        tmp_path):
    import subprocess
    import sys

    ds = noisy_dataset(tmp_path / "v", n=3, frames=120)
    log = tmp_path / "evaluate.log"
    with open(log, "wb") as f:           # stdout and stderr are a file, not a terminal
        rc = subprocess.run([sys.executable, "-m", "mhad_ext", "evaluate", str(ds), "--methods",
                             "raw,kf,tkf-rts", "--out", str(tmp_path / "rep")],
                            stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            cwd=tmp_path).returncode
    text = log.read_bytes().decode()
    assert rc == 0, text
    assert "\r" not in text
    assert "evaluate: 3/3 sequences (100 %)" in text            # the per-sequence progress line
    lines = text.splitlines()
    head = lines.index("time per method:")
    assert lines[head + 1].split() == ["method", "sequences", "frames", "seconds", "ms/frame"]
    rows = {r.split()[0]: r.split()[1:] for r in lines[head + 2:head + 5]}
    assert list(rows) == ["raw", "kf", "tkf-rts"]
    assert all(r[:2] == ["3", "360"] for r in rows.values())    # 3 sequences, 3 × 120 frames
    assert lines[head + 5].startswith("  all methods")


def test_plain_progress_prints_a_line_every_interval_with_sequence_and_method():
    import io

    from mhad_ext.core.progress import LineProgress, progress

    now = [0.0]
    stream = io.StringIO()
    bar = LineProgress(total=4, desc="evaluate", unit="sequences", file=stream, every_s=5.0,
                       clock=lambda: now[0])
    bar.set_postfix_str("S01_A01_R01: kf")
    now[0] = 6.0
    bar.set_postfix_str("S01_A01_R01: tkf-a")           # 6 s after the start: a line
    now[0] = 7.0
    bar.update(1)                                       # 1 s after the last line: none
    now[0] = 12.0
    bar.update(1)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines == ["evaluate: 0/4 sequences (0 %), 6 s elapsed; S01_A01_R01: tkf-a",
                     "evaluate: 2/4 sequences (50 %), 12 s elapsed, about 12 s left; "
                     "S01_A01_R01: tkf-a",
                     "evaluate: 2/4 sequences (50 %), 12 s elapsed, about 12 s left"]
    assert "\r" not in stream.getvalue()
    assert isinstance(progress(total=3, desc="x", file=io.StringIO()), LineProgress)
    assert not isinstance(progress(total=3, desc="x", disable=True), LineProgress)


@pytest.mark.slow
def test_report_of_synthetic_input_says_so_and_prints_no_gap_to_the_paper(tmp_path):
    real = evaluate_dataset(noisy_dataset(tmp_path / "real", n=1), methods=("raw", "kf"),
                            out_dir=tmp_path / "rep_real", log=lambda *a: None)
    md = (real["out_dir"] / "report.md").read_text()
    assert "gap (MPJPE − paper)" in md and "synthetic" not in md
    synth = evaluate_dataset(noisy_dataset(tmp_path / "synth", n=1, input_record={
        "kind": "synthetic", "generator_version": "1"}), methods=("raw", "kf"),
        out_dir=tmp_path / "rep_synth", log=lambda *a: None)
    md = (synth["out_dir"] / "report.md").read_text()
    top = md.split("## Table 1")[0]
    assert "**The input of this dataset is synthetic**" in top and "not compared" in top
    assert "gap (MPJPE" not in md and "− paper" not in md
    assert "The paper's order" not in md
    table2 = md.split("## Table 2")[1].split("\n\n")[1].splitlines()
    assert table2[0] == ("| method | MPJPE | RMSE per coordinate | MPJPE root-relative | "
                         "RMSE root-relative | the paper's MPJPE (real data) | > 200 mm | "
                         "coverage |")
    assert table2[2].startswith("| raw | ") and "| 8.4 |" in table2[2]   # the paper's, labelled
    assert all(row.count("|") == 9 for row in table2)                    # 8 columns, no gap
    rep = json.loads((synth["out_dir"] / "report.json").read_text())
    assert rep["synthetic"] is True and rep["paper"]["comparable"] is False


def test_table_1_is_titled_for_the_input_and_every_method():
    rng = np.random.default_rng(0)
    ref = rng.normal(0, 100, (30, 16, 3))
    ok = np.ones((30, 16), bool)
    item = Scored("S01_A01_R01", 30.0, ref + 5, ok, ref, ok, {"raw": ref + 5, "kf": ref + 2},
                  {"raw": 0.0, "kf": 0.01})
    md = render_report(score([item], MHAD16), title="t", condition=None, skipped={},
                       skeleton=MHAD16, n_sequences=1, n_frames=30)
    assert "## Table 1: per-joint MPJPE (mm) of the input (`raw`) and of every method" in md
    assert "| joint | raw | kf |" in md and "per-joint error of the input (mm)" not in md


@pytest.mark.slow
def test_trajectory_shows_the_most_moving_joint_with_mostly_valid_input(tmp_path):
    # RWrist: the largest error, but valid in 3 frames only (what the old figure picked);
    # LElbow of the second sequence moves most among the well-measured joints
    from mhad_ext.evaluation import trajectory_choice

    t = np.arange(120) / 30.0
    items = []
    for k in range(2):
        ref = np.zeros((120, 16, 3))
        ref[..., 0] = 100 * np.sin(2 * np.pi * 0.5 * t)[:, None]
        if k == 1:
            ref[:, MHAD16.index("LElbow"), 0] *= 4
        x = ref + 10.0
        mask = np.ones((120, 16), bool)
        mask[:, MHAD16.index("RWrist")] = False
        mask[[10, 50, 90], MHAD16.index("RWrist")] = True
        x[:, MHAD16.index("RWrist")] += 500.0
        mask[:, MHAD16.index("LElbow")] &= np.arange(120) % 20 != 0   # 95 % valid
        items.append(Scored(f"S01_A01_R0{k + 1}", 30.0, x, mask, ref, np.ones((120, 16), bool),
                            {"raw": np.where(mask[..., None], x, np.nan)}, {"raw": 0.0}))
    assert trajectory_choice(items) == (1, MHAD16.index("LElbow"), pytest.approx(0.95))
    from mhad_ext.evaluation import write_figures

    info = write_figures(tmp_path, items, score(items, MHAD16), MHAD16)["trajectory.png"]
    assert (info["sequence"], info["joint"]) == ("S01_A01_R02", "LElbow")
    assert info["title"].startswith("S01_A01_R02, joint LElbow") and "95 % valid" in info["title"]


@pytest.mark.slow
def test_skeleton_figure_names_sequence_frame_and_time_with_equal_aspect_views():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mhad_ext.evaluation import SIDE_COLOURS, side_of, skeleton_figure

    assert [side_of(n) for n in ("LHip", "RWrist", "LeftArm", "rfemur", "Neck", "root")] == [
        "left", "right", "left", "right", "centre", "centre"]
    rng = np.random.default_rng(1)
    pose = np.array([[0, 950, 0], [100, 950, 0], [100, 500, 0], [100, 80, 0], [100, 0, 150],
                     [-100, 950, 0], [-100, 500, 0], [-100, 80, 0], [-100, 0, 150],
                     [0, 1450, 0], [180, 1420, 0], [220, 1150, 0], [240, 900, 0],
                     [-180, 1420, 0], [-220, 1150, 0], [-240, 900, 0]], float)
    ref = pose[None] + rng.normal(0, 5, (60, 16, 3))
    ok = np.ones((60, 16), bool)
    item = Scored("S02_A05_R03", 30.0, ref + 20, ok, ref, ok, {"kf": ref + 10}, {"kf": 0.0})
    fig, info = skeleton_figure(item, MHAD16, "kf", frame=45)
    try:
        assert fig._suptitle.get_text() == "S02_A05_R03, frame 45 (t = 1.50 s)" == info["title"]
        assert (info["sequence"], info["frame"], info["time_s"]) == ("S02_A05_R03", 45, 1.5)
        axes = fig.axes
        assert len(axes) == 6 and all(ax.get_aspect() == 1.0 for ax in axes)
        assert [ax.get_title() for ax in axes[:3]] == ["reference, front view",
                                                      "input, front view", "kf, front view"]
        assert axes[3].get_title() == "reference, side view"
        colours = {matplotlib.colors.to_hex(line.get_color()) for line in axes[0].lines}
        assert {matplotlib.colors.to_hex(SIDE_COLOURS[s]) for s in ("left", "right")} <= colours
        # the front view is across the body: the shoulders are 360 mm apart on its x axis
        x0, x1 = axes[0].get_xlim()
        assert x1 - x0 > 360 and axes[0].get_ylim()[1] > 1450
    finally:
        plt.close(fig)


@pytest.mark.slow
def test_outputs_are_missing_over_long_input_gaps_in_every_method(tmp_path):
    """30 Hz: a 1 s gap of LWrist is missing in every method's output (and not counted in the
    coverage), a 0.2 s gap of RWrist is bridged; the same holds for any method that fills
    gaps, because the limit is applied to every output."""
    from mhad_ext.evaluation import METHODS, Method

    lw, rw = MHAD16.index("LWrist"), MHAD16.index("RWrist")
    ds = noisy_dataset(tmp_path / "v", n=1, frames=150, gaps=((lw, 40, 70), (rw, 40, 46)))
    fill_all = Method("test-fill-all", lambda x, mask, ctx: np.nan_to_num(x), "fills every gap",
                      in_paper=False)
    r = evaluate_dataset(ds, methods=("raw", "kf", "kf-rts", "tkf", "tkf-rts", "test-fill-all"),
                         out_dir=tmp_path / "rep", log=lambda *a: None,
                         extra_methods={"test-fill-all": fill_all})
    assert "test-fill-all" not in METHODS          # a user's method never enters the registry
    for name in ("kf", "kf-rts", "tkf", "tkf-rts", "test-fill-all"):
        valid_pairs = 150 * 16 - 30              # the long gap's samples have no output
        assert r["results"][name]["coverage"] == pytest.approx(valid_pairs / (150 * 16)), name
    assert r["results"]["raw"]["coverage"] == pytest.approx((150 * 16 - 36) / (150 * 16))
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "max_gap_s = 0.5 s" in md
    # BRACE fills gaps with its own smoother: its output goes through the same limit
    from mhad_ext.evaluation import MethodContext, run_methods

    seq = open_dataset(ds)["S01_A01_R01"]
    outputs, _, skipped = run_methods(seq.positions, seq.mask, MethodContext(
        30.0, MHAD16, camera_centre_mm=np.array([0.0, 1000.0, 3000.0])), ["brace-nomodel"])
    out = outputs["brace-nomodel"]
    assert np.isnan(out[40:70, lw]).all() and np.isfinite(out[40:46, rw]).all()
    # --max-gap-s inf bridges every gap again; a negative one is refused by name
    assert main(["evaluate", str(ds), "--methods", "kf-rts", "--max-gap-s", "inf",
                 "--out", str(tmp_path / "rep2")]) == 0
    rep = json.loads((tmp_path / "rep2" / "report.json").read_text())
    assert rep["methods"]["kf-rts"]["coverage"] == pytest.approx(1.0)
    assert rep["max_gap_s"] == "inf" and "max_gap_s = inf" in (tmp_path / "rep2" / "report.md").read_text()
    assert main(["evaluate", str(ds), "--max-gap-s", "-1", "--out", str(tmp_path / "r3")]) == 2
    assert not (tmp_path / "r3").exists()


def test_evaluate_stage_blanks_long_gaps_with_max_gap_s():
    from mhad_ext.core.errors import ConfigError
    from mhad_ext.pipeline.config import load_pipeline
    from mhad_ext.pipeline.stage import StageContext, get_stage
    from mhad_ext.stages import evaluate  # noqa: F401  (registers the stage)

    DEFAULTS = get_stage("evaluate").defaults

    lw, rw = MHAD16.index("LWrist"), MHAD16.index("RWrist")
    t = np.arange(150) / 30.0
    ref = 500 + 200 * np.sin(2 * np.pi * 0.4 * t)[:, None, None] * np.ones((1, 16, 3))
    mask = np.ones((150, 16), bool)
    mask[40:70, lw] = False                  # 1 s
    mask[40:46, rw] = False                  # 0.2 s
    x = np.where(mask[..., None], ref + 10.0, np.nan)

    def run(**params):
        seq = Sequence("S01_A01_R01", {"time_s": t, "positions": x.astype(np.float32),
                                       "mask": mask, "reference": ref.astype(np.float32),
                                       "reference_mask": np.ones((150, 16), bool)},
                       MHAD16.joint_names, MHAD16.parents, 30.0, "test", reference="reference",
                       position_fields=("positions", "reference"))
        p = {**DEFAULTS, "methods": "raw,kf,kf-rts,tkf,tkf-rts", **params}
        return get_stage("evaluate").compute(StageContext("S01_A01_R01", p, {"debias": seq}))

    assert DEFAULTS["max_gap_s"] == 0.5
    out = run()
    for m in ("kf", "kf-rts", "tkf", "tkf-rts"):
        valid = out.arrays[f"enh_{m}_mask"]
        assert not valid[40:70, lw].any() and valid[40:46, rw].all(), m
        assert np.isnan(out.arrays[f"enh_{m}"][40:70, lw]).all()
    assert run(max_gap_s=float("inf")).arrays["enh_kf-rts_mask"].all()
    with pytest.raises(ConfigError, match="max_gap_s"):     # refused when the pipeline loads
        load_pipeline(overrides=["evaluate.max_gap_s=-1"])


@pytest.mark.slow
def test_report_of_the_authors_rear_set_says_how_far_it_is_from_its_mocap(tmp_path):
    from mhad_ext.io.published import RELEASE
    from mhad_ext.stages.importer import REAR_SET_NOTE

    rear = evaluate_dataset(noisy_dataset(tmp_path / "rear", n=1, attrs={
        "facing": "rear", "release": RELEASE}), methods=("raw",), out_dir=tmp_path / "r1",
        log=lambda *a: None)
    md = (rear["out_dir"] / "report.md").read_text()
    assert f"**The authors' rear set.** {REAR_SET_NOTE}" in md.split("## Table 1")[0]
    front = evaluate_dataset(noisy_dataset(tmp_path / "front", n=1, attrs={
        "facing": "front", "release": RELEASE}), methods=("raw",), out_dir=tmp_path / "r2",
        log=lambda *a: None)
    assert "rear set" not in (front["out_dir"] / "report.md").read_text()


def test_the_papers_table_1_per_joint_with_its_numbers_beside_ours():
    """Ours per joint in the paper's numbering (our reading: the release's order) beside the
    paper's Table 1, for the methods it has (D-Mocap = raw, EKF, UKF, TKF, AE); on synthetic
    input ours alone."""
    from mhad_ext.evaluation.paper import PAPER_TABLE1_CM, PAPER_TABLE1_JOINTS, table1_lines

    per_joint = np.arange(16) * 10.0 + 5.0            # joint j: 5 + 10 j mm
    order = [MHAD16.joint_names.index(j) for j in PAPER_TABLE1_JOINTS]
    assert order == list(range(16))                  # the paper's 1–16 are MHAD16's order
    results = {m: {"per_joint_mpjpe_mm": list(per_joint * (1 + k)), "mpjpe_mm": 80.0 + k}
               for k, m in enumerate(("raw", "kf", "ekf", "ukf", "tkf"))}
    lines = table1_lines(results, MHAD16.joint_names, comparable=True)
    md = "\n".join(lines)
    assert "| joint | raw | raw (paper) | ekf | ekf (paper) | ukf | ukf (paper) | tkf | tkf (paper) |" in md
    row13 = next(x for x in lines if x.startswith("| 13 LWrist |"))
    cells = [c.strip() for c in row13.strip("|").split("|")]
    assert cells[1:3] == [f"{125 / 10:.2f}", f"{PAPER_TABLE1_CM['raw'][12]:.1f}"]   # 12.50 | 19.4
    assert cells[3:5] == [f"{375 / 10:.2f}", "13.6"]                   # ekf: 3 × 125 mm, paper
    assert "| mean | **8.00** | **8.4** | **8.20** | **6.7** |" in md
    assert "| kf |" not in md and " kf (paper)" not in md.replace("ekf (paper)", "").replace("tkf (paper)", "")   # no plain KF in the paper's Table 1
    synthetic = "\n".join(table1_lines(results, MHAD16.joint_names, comparable=False))
    assert "(paper)" not in synthetic and "19.4" not in synthetic and "not set beside" in synthetic


@pytest.mark.slow
def test_a_method_with_a_many_function_runs_once_for_many_sequences(tmp_path):
    """run_methods_many (what `mhad_ext evaluate` calls) runs a method's ``many`` function once
    for the sequences of a chunk, with the same outputs as one call per sequence; its time is
    shared in proportion to the frames; when it cannot run on one sequence, each runs alone,
    so only that one is skipped and says why."""
    from mhad_ext.methods.registry import Method, MethodContext, run_methods, run_methods_many

    calls = []

    def one(x, mask, ctx, gain=1.0):
        if not np.isfinite(x).any():
            raise ValueError("no valid sample")
        return x * gain

    def many(xs, masks, ctxs, gain=1.0):
        calls.append(len(xs))
        return [one(x, m, c, gain) for x, m, c in zip(xs, masks, ctxs)]

    m = Method("test-gain", one, "x × gain", in_paper=False, options={"gain": 2.0}, many=many)
    rng = np.random.default_rng(0)
    xs = [rng.normal(0, 100, (n, 16, 3)) for n in (30, 60, 90)]
    masks = [np.ones(x.shape[:2], bool) for x in xs]
    ctxs = [MethodContext(30.0, MHAD16) for _ in xs]
    runs = run_methods_many(xs, masks, ctxs, ["raw", "test-gain"], extra={"test-gain": m})
    assert calls == [3]
    for x, mask, ctx, (outputs, _, skipped) in zip(xs, masks, ctxs, runs):
        plain, _, _ = run_methods(x, mask, ctx, ["raw", "test-gain"], extra={"test-gain": m})
        assert outputs.keys() == plain.keys() == {"raw", "test-gain"} and not skipped
        np.testing.assert_array_equal(outputs["test-gain"], plain["test-gain"])
        np.testing.assert_array_equal(outputs["test-gain"], 2.0 * x)
    shares = [r[1]["test-gain"] / len(x) for r, x in zip(runs, xs)]
    assert shares == pytest.approx([shares[0]] * 3, rel=1e-9)
    # one sequence it cannot run on: the others still have their outputs
    calls.clear()
    xs[1][:] = np.nan
    runs = run_methods_many(xs, masks, ctxs, ["test-gain"], extra={"test-gain": m})
    assert calls == [3]
    assert [sorted(r[0]) for r in runs] == [["test-gain"], [], ["test-gain"]]
    assert runs[1][2] == {"test-gain": "cannot run on this data: no valid sample"}
    # `mhad_ext evaluate` gives it the sequences of a chunk together
    calls.clear()
    ds = noisy_dataset(tmp_path / "v", n=3, frames=120)
    r = evaluate_dataset(ds, methods=("raw", "test-gain"), out_dir=tmp_path / "rep",
                         log=lambda *a: None, extra_methods={"test-gain": m})
    assert calls == [3] and r["results"]["test-gain"]["coverage"] == pytest.approx(1.0)


@pytest.mark.slow
def test_workers_give_the_same_report_as_one_process(tmp_path, monkeypatch):
    """`evaluate --workers 2` runs the chunks in two spawned processes: every output, hence
    every score, is the one of the serial run (these methods are numpy only, so exactly); a
    method that cannot be sent to a worker is refused by name before anything runs."""
    import mhad_ext.evaluation.run as run
    from mhad_ext.core.errors import ConfigError, MhadExtError
    from mhad_ext.evaluation import Method

    monkeypatch.setattr(run, "CHUNK_FRAMES", 200)          # 4 chunks of 2 sequences
    ds = noisy_dataset(tmp_path / "v", n=8, frames=100)
    methods = ("raw", "kf", "tkf-rts", "ekf", "ukf")
    one = evaluate_dataset(ds, methods=methods, out_dir=tmp_path / "one", log=lambda *a: None)
    assert main(["evaluate", str(ds), "--methods", ",".join(methods), "--workers", "2",
                 "--out", str(tmp_path / "two")]) == 0
    two = json.loads((tmp_path / "two" / "report.json").read_text())
    for m in methods:
        for key in ("mpjpe_mm", "rmse_coord_mm", "coverage", "bone_error_mm"):
            assert two["methods"][m][key] == one["results"][m][key], (m, key)
    assert main(["evaluate", str(ds), "--workers", "0", "--out", str(tmp_path / "z")]) == 2
    local = Method("test-local", lambda x, mask, ctx: x, "the input", in_paper=False)
    with pytest.raises(ConfigError, match="cannot be sent to worker processes"):
        evaluate_dataset(ds, methods=("raw", "test-local"), out_dir=tmp_path / "three",
                         extra_methods={"test-local": local}, workers=2, log=lambda *a: None)
    assert not (tmp_path / "three").exists()
    # a worker that dies (here it exits; in life, killed out of memory) is said so, with the fix
    dies = Method("test-dies", _exit_worker, "kills its process", in_paper=False)
    with pytest.raises(MhadExtError, match="worker process of evaluate .* died") as e:
        evaluate_dataset(ds, methods=("raw", "test-dies"), out_dir=tmp_path / "four",
                         extra_methods={"test-dies": dies}, workers=2, log=lambda *a: None)
    assert "--workers 1" in str(e.value) and not (tmp_path / "four").exists()


def _exit_worker(x, mask, ctx):
    """A method that ends its (worker) process at once, as the system's OOM killer would."""
    import os

    os._exit(1)


TIMING_KEYS = ("ms_per_frame", "seconds")


@pytest.mark.slow
def test_evaluate_on_a_dask_scheduler_gives_the_report_of_one_process(tmp_path, monkeypatch,
                                                                      dask_scheduler):
    """`evaluate --scheduler tcp://…` runs the chunks on a real cluster (a `dask scheduler` and
    two `dask worker` processes): every figure of the numpy methods is the one of a run in this
    process, bit for bit; the autoencoder's (PyTorch, float32) within 1e-3 mm, as its sums are
    regrouped by the thread count (one PyTorch thread per chunk on the workers)."""
    import mhad_ext.evaluation.run as run

    monkeypatch.setattr(run, "CHUNK_FRAMES", 200)          # 4 chunks of 2 sequences
    ds = noisy_dataset(tmp_path / "v", n=8, frames=100)
    methods = ["raw", "kf", "tkf-rts"]
    model = []
    if torch_import_error() is None:
        assert main(["train-ae", "--train", str(ds), "--skeleton", "mhad16", "--out",
                     str(tmp_path / "ae.pt"), "--epochs", "1", "--window", "60",
                     "--no-progress"]) == 0
        methods.append("ae")
        model = ["--model", str(tmp_path / "ae.pt")]
    reports = {}
    before = dask_tasks_done(dask_scheduler).get("dask_chunk", 0)
    for name, where in (("one", []), ("dask", ["--scheduler", dask_scheduler])):
        assert main(["evaluate", str(ds), "--methods", ",".join(methods), *model, *where,
                     "--out", str(tmp_path / name)]) == 0
        reports[name] = json.loads((tmp_path / name / "report.json").read_text())["methods"]
    assert dask_tasks_done(dask_scheduler).get("dask_chunk", 0) - before == 4    # the 4 chunks ran there
    assert set(reports["dask"]) == set(reports["one"]) >= set(methods)
    for m in methods:
        one, dask = reports["one"][m], reports["dask"][m]
        assert set(one) == set(dask) and "mpjpe_mm" in one, m
        for key in (k for k in one if k not in TIMING_KEYS):
            if m == "ae":
                _assert_close(dask[key], one[key], 1e-3, (m, key))
            else:
                assert dask[key] == one[key], (m, key)


def _assert_close(a, b, tol: float, where) -> None:
    """``a`` equals ``b`` (numbers, or dicts and lists of them), floats within ``tol``."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and set(a) == set(b), where
        for k in b:
            _assert_close(a[k], b[k], tol, (*where, k))
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_close(x, y, tol, (*where, i))
    elif isinstance(b, float):
        assert a == pytest.approx(b, abs=tol, nan_ok=True), where
    else:
        assert a == b, where


@pytest.mark.slow
def test_evaluate_and_enhance_name_a_scheduler_that_does_not_answer(tmp_path, capsys):
    """A --scheduler that does not answer (or a wrong combination of options) is a one-line
    error naming the address and the fix; nothing is written."""
    import socket

    ds = noisy_dataset(tmp_path / "v", n=2, frames=60)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"   # nobody listens there
    for cmd in (["evaluate", str(ds), "--methods", "raw,kf", "--out", str(tmp_path / "e")],
                ["enhance", str(ds), "--method", "kf", "--out", str(tmp_path / "n"),
                 "--no-progress"]):
        capsys.readouterr()
        assert main(cmd + ["--scheduler", address, "--connect-timeout", "0.5"]) == 2, cmd
        err = capsys.readouterr().err
        assert f"--scheduler {address}: no Dask scheduler answered within 0.5 s" in err, err
        assert "dask scheduler --port PORT" in err and "--workers N" in err
        assert main(cmd + ["--scheduler", address, "--workers", "2"]) == 2
        assert "give one of them: --workers N or --scheduler" in capsys.readouterr().err
        assert main(cmd + ["--scheduler", address, "--connect-timeout", "0"]) == 2
        assert "--connect-timeout must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "e").exists() and not (tmp_path / "n" / "mhad_test_kf").exists()
