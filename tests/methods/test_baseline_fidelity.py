"""Issue 16, the audit of the baselines against the paper: each item has a test here that fails
on the code before the fix (the root path of AE-only, world and root-relative scores, the
paper's Table 6, the sparsity term, the paper protocol, the centred window, nested tuning,
tkf-paper, the metric per paper table, both bone length errors, the robust hip height, and no
score for derived joints)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import noisy_dataset

from mhad_ext.cli import main
from mhad_ext.core.skeletons import CMU21P, MHAD16
from mhad_ext.evaluation import Scored, evaluate_dataset, render_report, score
from mhad_ext.methods import kalman
from mhad_ext.methods.registry import DEFAULT_METHODS, METHODS, MethodContext, run_methods

FPS = 30.0


def _item(x, ref, outputs, mask=None):
    mask = np.ones(x.shape[:2], bool) if mask is None else mask
    return Scored("S01_A01_R01", FPS, x, mask, ref, np.ones(ref.shape[:2], bool), outputs,
                  {m: 0.1 for m in outputs})


def _walk(frames=120, joints=16, seed=0):
    """A (T, J, 3) mm figure walking along x, its joints swaying."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / FPS
    base = rng.normal(0, 300, (1, joints, 3)) + [0, 900, 0]
    return base + 150 * np.sin(2 * np.pi * 0.7 * t + rng.uniform(0, 6, (1, joints, 3))) \
        + t * np.array([800.0, 0, 0])


# --- 1. world-frame and root-relative scores ---------------------------------------------------

def test_scores_are_world_frame_and_root_relative():
    ref = _walk()
    shift = np.random.default_rng(1).normal(0, 80, (len(ref), 1, 3))      # the whole body moves
    item = _item(ref, ref, {"translated": ref + shift})
    r = score([item], MHAD16)["translated"]
    assert r["mpjpe_mm"] > 100 and r["rmse_coord_mm"] > 60
    assert r["mpjpe_rootrel_mm"] == pytest.approx(0.0, abs=1e-9)      # no local error at all
    assert r["rmse_coord_rootrel_mm"] == pytest.approx(0.0, abs=1e-9)
    # local error only in one joint: root-relative sees it, and the root itself is left out
    bent = ref.copy()
    bent[:, MHAD16.index("LWrist"), 1] += 30.0
    r = score([_item(ref, ref, {"bent": bent})], MHAD16)["bent"]
    assert r["mpjpe_rootrel_mm"] == pytest.approx(30.0 / 15)            # 15 joints besides MidHip
    assert r["mpjpe_mm"] == pytest.approx(30.0 / 16)


# --- 1. AE-only's root path -------------------------------------------------------------------

def test_ae_only_can_take_the_filters_root_path_instead_of_the_raw_one(tiny_ae_model):
    from motions import walking_figure as synthetic_motion

    from mhad_ext.methods.autoencoder import reconstruct
    from mhad_ext.methods.latent import ae_only, robust_hip_height_mm

    model = tiny_ae_model
    clean = synthetic_motion(240, np.random.default_rng(11), walk_mm_s=500)
    noisy = clean + np.random.default_rng(12).normal(0, 100, clean.shape)
    filt = {"fps": FPS, "q": 3e6, "r": 1e4, "adaptive": kalman.AdaptiveLimits(c=5.0)}
    out = ae_only(noisy, None, model, root_path="tkf", root_filter=filt, hip_height_mm=830.0)
    root = kalman.tkf(noisy[:, :1], **filt)[:, 0]
    np.testing.assert_allclose(out[:, 0, [0, 2]] - reconstruct(
        model, noisy, hip_height_mm=830.0, root_xz_mm=root[:, [0, 2]])[:, 0, [0, 2]], 0.0)
    raw = ae_only(noisy, None, model, hip_height_mm=830.0)
    # the raw root's x/z noise is in every joint of AE-only; the filter's root path is cleaner
    err_x = lambda y: np.sqrt(np.mean((y[..., 0] - clean[..., 0]) ** 2))  # noqa: E731
    assert err_x(out) < 0.8 * err_x(raw)
    # the registry's ae-tkf-root runs it with the tkf method's filter
    ctx = MethodContext(FPS, MHAD16, models={"ae": model},
                        params={"q": 3e6, "r": 1e4, "tkf_c": 5.0})
    outputs, _, skipped = run_methods(noisy, np.ones(noisy.shape[:2], bool), ctx,
                                      ["ae", "ae-tkf-root", "tkf"])
    assert not skipped
    hip = robust_hip_height_mm(noisy, None, model, fps=FPS, q=3e6, r=1e4)
    np.testing.assert_allclose(outputs["ae-tkf-root"], reconstruct(
        model, noisy, hip_height_mm=hip, root_xz_mm=outputs["tkf"][:, 0, [0, 2]]), atol=1e-9)
    np.testing.assert_allclose(outputs["ae"], reconstruct(model, noisy, hip_height_mm=hip),
                               atol=1e-9)
    assert "ae-tkf-root" in DEFAULT_METHODS and not METHODS["ae-tkf-root"].in_paper


# --- 2. the paper's Table 6 -------------------------------------------------------------------

def test_the_papers_own_table_6_fits_its_diff_formula_in_every_row_the_repository_has():
    # oracle: the paper's M and D columns reproduce its "% Diff." column with (D − M)/D (the
    # rate of increase over M, (D − M)/M, gives 472 % for the upper right, not 82.5 %)
    from mhad_ext.algorithms.metrics import speed_diff_pct
    from mhad_ext.evaluation.paper import PAPER_TABLE6, PAPER_TABLE6_ROWS

    assert set(PAPER_TABLE6) == {"upper_body", "upper_right"} <= set(PAPER_TABLE6_ROWS)
    assert len(PAPER_TABLE6_ROWS) == 8
    for row in PAPER_TABLE6.values():
        assert abs(speed_diff_pct(row["dmocap_speed"], row["mocap_speed"])
                   - row["diff_pct"]) <= 0.5


def test_table_6_has_the_papers_eight_rows_its_diff_formula_and_its_figures_beside_ours():
    ref = _walk(frames=90)
    x = ref + np.random.default_rng(2).normal(0, 20, ref.shape)            # jitter adds speed
    r = score([_item(x, ref, {"raw": x, "kf": kalman.kf(x, fps=FPS, rts=True)})], MHAD16)
    quads = r["raw"]["quadrants"]
    assert list(quads) == ["upper_body", "lower_body", "left_side", "right_side",
                           "upper_left", "upper_right", "lower_left", "lower_right"]

    def speed(p, names):        # independent: per joint mean |Δx|·fps, then over the joints
        idx = [MHAD16.index(n) for n in names]
        return np.mean(np.linalg.norm(np.diff(p[:, idx], axis=0), axis=-1).mean(0)) * FPS

    arms = ("LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow", "RWrist")
    m, d = speed(ref, arms), speed(x, arms)
    ub = quads["upper_body"]
    assert ub["input_ref_speed_mm_s"] == pytest.approx(m, rel=1e-9)
    assert ub["input_speed_mm_s"] == pytest.approx(d, rel=1e-9)
    assert ub["input_speed_diff_pct"] == pytest.approx(100 * (d - m) / d, rel=1e-9)
    md = render_report(r, title="t", condition="mhad", skipped={}, skeleton=MHAD16,
                       n_sequences=1, n_frames=90)
    speeds, errors = (part.split("\n\n")[0].splitlines()
                      for part in md.split("## Table 6")[1].split("\n\n| region")[1:3])
    assert speeds[0].startswith(" | joints | M | D | % Diff. (D − M)/D | paper M | paper D | "
                                "paper % Diff. |")
    row = {line.split(" | ")[0][2:]: line.split(" | ") for line in speeds[2:]}
    assert list(row) == ["upper body", "lower body", "left side", "right side", "upper left",
                         "upper right", "lower left", "lower right"]
    assert row["upper body"][4] == f"{100 * (d - m) / d:.1f} %"
    assert row["upper body"][5:8] == ["7.1", "31.2", "77.2 % |"]
    assert row["upper right"][5:8] == ["8.0", "45.8", "82.5 % |"]
    assert row["lower left"][5:8] == ["n/a", "n/a", "n/a |"]
    assert errors[0].startswith(" | raw | paper D-Mocap | ae | paper AE | tkf-a | paper TKF-A | "
                                "tkf-a improvement | paper improvement | kf |")
    assert len(errors) == 2 + 8


# --- 3. the sparsity term --------------------------------------------------------------------

def test_the_sparsity_term_penalises_the_weights_by_default_and_the_hidden_units_as_an_option():
    torch = pytest.importorskip("torch", reason="PyTorch is the optional extra mhad-ext[enhance]")
    from helpers import TINY_AE
    from motions import walking_windows as training_windows

    from mhad_ext.methods.ae_network import ConvAutoencoder
    from mhad_ext.methods.ae_train import _loss, train_autoencoder

    net = ConvAutoencoder(3 * 17, n_hidden=8, dropout=0.0).eval()
    x = torch.randn(2, 51, 16)
    valid = torch.ones_like(x)
    with torch.no_grad():
        total, recon, term = _loss(net, x, valid, 0.5, None)
    assert float(term) == pytest.approx(float(net.encoder.weight.detach().abs().mean()))
    assert float(total) == pytest.approx(float(recon) + 0.5 * float(term), rel=1e-6)
    with torch.no_grad():
        _, _, hidden = _loss(net, x, valid, 0.5, None, sparsity="hidden")
        assert float(hidden) == pytest.approx(float(net.encode(x).abs().mean()))
    model = train_autoencoder(training_windows(n=8), "mhad16", **{**TINY_AE, "epochs": 2})
    assert model.hyperparameters["sparsity"] == "weights"
    assert "mean_abs_weights" in model.training["history"][-1]
    with pytest.raises(ValueError, match="sparsity"):
        train_autoencoder(training_windows(n=8), "mhad16", **{**TINY_AE, "epochs": 1},
                          sparsity="theta")


# --- 4. bias removal after recovery: the paper protocol ----------------------------------------

@pytest.mark.slow
def test_paper_protocol_rows_remove_each_methods_bias_with_the_reference(tmp_path):
    from mhad_ext.methods.registry import Method

    offset = np.array([60.0, -40.0, 20.0])
    biased = Method("biased", lambda x, mask, ctx: np.where(mask[..., None], x, np.nan) + offset,
                    "the input shifted by a constant", False)
    ds = noisy_dataset(tmp_path / "v", n=2, sigma=10.0)
    r = evaluate_dataset(ds, methods=("raw", "biased"), out_dir=tmp_path / "rep",
                         extra_methods={"biased": biased}, paper_protocol=True,
                         log=lambda *a: None)["results"]
    assert set(r) == {"raw", "biased", "biased (paper protocol)"}
    assert r["biased"]["mpjpe_mm"] > 70
    assert r["biased (paper protocol)"]["mpjpe_mm"] == pytest.approx(r["raw"]["mpjpe_mm"], rel=0.02)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "**(paper protocol)**" in md and "tkf-a-bones (paper protocol)" in md
    assert main(["evaluate", str(ds), "--methods", "raw,kf", "--paper-protocol",
                 "--out", str(tmp_path / "cli")]) == 0
    assert "kf (paper protocol)" in json.loads((tmp_path / "cli" / "report.json").read_text())[
        "methods"]


# --- 5. the adaptive-limit window, causal or centred ------------------------------------------

def test_the_adaptive_limit_window_can_be_centred_at_the_previous_step():
    y = np.zeros((100, 1))
    y[60:] = 50.0                                         # one step of 50 mm between 59 and 60
    valid = np.ones_like(y, bool)
    causal = kalman.adaptive_half_width_mm(y, valid, 1.0, 20, 0.0)[:, 0]
    centred = kalman.adaptive_half_width_mm(y, valid, 1.0, 20, 0.0, centred=True)[:, 0]
    assert causal[60] == 0 and causal[61] == 50 and causal[79] == 50 and causal[80] == 0
    # centred at k − 1: the 20 frames k − 11 … k + 8 see the step from k = 52 on, until k = 70
    assert centred[51] == 0 and centred[52] == 50 and centred[70] == 50 and centred[71] == 0
    assert not kalman.AdaptiveLimits().centred                    # the default stays causal
    z = _walk(frames=90)[:, :2] + np.random.default_rng(3).normal(0, 30, (90, 2, 3))
    a = kalman.tkf(z, fps=FPS, adaptive=kalman.AdaptiveLimits(c=1.0))
    b = kalman.tkf(z, fps=FPS, adaptive=kalman.AdaptiveLimits(c=1.0, centred=True))
    assert not np.array_equal(a, b)


# --- 7. tkf-paper beside the tuned TKF --------------------------------------------------------

def _paper_tkf(y, fps, q, r, window, v0_std=kalman.DEFAULT_V0_STD_MM_S):
    """The paper's velocity-adaptive TKF written from its equations (docs/formats.md §5), one
    channel at a time, for a (T,) series without missing samples: constant velocity, white
    acceleration q; limits T = x̂_{k−1} ∓ max|Δy| over the W frames centred at k − 1 (one more
    before than after for an even W), the measurement clipped to them; Allik's update."""
    from math import erf, exp, pi, sqrt

    def cdf(u):
        return 0.5 * (1 + erf(u / sqrt(2)))

    def pdf(u):
        return exp(-u * u / 2) / sqrt(2 * pi)

    dt, sigma = 1 / fps, sqrt(r)
    F = np.array([[1, dt], [0, 1]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    x, P = np.array([y[0], 0.0]), np.diag([r, v0_std**2])
    out = [x[0]]
    for k in range(1, len(y)):
        frames = range(max(k - 1 - window // 2, 0), min(k - 1 + (window - 1) // 2, len(y) - 1) + 1)
        h = max(abs(y[j] - y[j - 1]) for j in frames if j - 1 in frames)
        lo, hi = x[0] - h, x[0] + h
        x, P = F @ x, F @ P @ F.T + Q
        yk = min(max(y[k], lo), hi)
        z = x[0]
        a, b = (lo - z) / sigma, (hi - z) / sigma
        p_un = cdf(b) - cdf(a)
        if p_un >= 1e-12:
            lam = (pdf(a) - pdf(b)) / p_un
            ey = p_un * (z + sigma * lam) + cdf(a) * lo + (1 - cdf(b)) * hi
            r_t = max(r * (1 + (a * pdf(a) - b * pdf(b)) / p_un - lam * lam), 0.0)
            K = P[:, 0] * p_un / (p_un**2 * P[0, 0] + r_t)
            x = x + K * (yk - ey)
            P = P - np.outer(K * p_un, P[0])
        out.append(x[0])
    return np.array(out)


def test_tkf_paper_is_the_papers_rule_as_written_and_runs_by_default():
    m = METHODS["tkf-paper"]
    assert "tkf-paper" in DEFAULT_METHODS and m.in_paper and "tkf_c" not in m.params
    # 10 mm noise against r = 900 mm²: the window's largest step is mostly under 3σ = 90 mm,
    # so a 3σ floor (ours, not the paper's) would set the limits most of the time
    x = _walk(frames=90) + np.random.default_rng(4).normal(0, 10, (90, 16, 3))
    mask = np.ones(x.shape[:2], bool)
    ctx = MethodContext(FPS, MHAD16, params={"q": 2e6, "r": 900.0, "tkf_c": 0.05})
    ours = m.run(x, mask, ctx)
    flat = x.reshape(90, -1)
    paper = np.stack([_paper_tkf(flat[:, i], FPS, 2e6, 900.0, 60) for i in range(flat.shape[1])],
                     axis=1).reshape(x.shape)
    np.testing.assert_allclose(ours, paper, rtol=0, atol=1e-6)         # mm
    assert not np.array_equal(m.run(x, mask, ctx), METHODS["tkf"].run(x, mask, ctx))
    item = _item(x, _walk(frames=90), {"tkf": METHODS["tkf"].run(x, mask, ctx),
                                       "tkf-paper": m.run(x, mask, ctx)})
    md = render_report(score([item], MHAD16), title="t", condition="mhad", skipped={},
                       skeleton=MHAD16, n_sequences=1, n_frames=90)
    rows = md.split("## What each row tests")[1].split("\n\n")[1]
    assert "- `tkf`: " in rows and "- `tkf-paper`: the paper's velocity-adaptive TKF" in rows


# --- 6. nested tuning per fold -----------------------------------------------------------------

@pytest.mark.slow
def test_cross_subject_tunes_the_filters_on_the_training_subjects_only(tmp_path, monkeypatch):
    from mhad_ext.evaluation import run as run_module
    from mhad_ext.evaluation import tune_filter_params
    from mhad_ext.shards.dataset import open_dataset

    ds = noisy_dataset(tmp_path / "v", n=3, frames=150, sigma=60.0)
    seen = []                           # the subjects of the sequences each tuning was given

    def spy(seqs, **kw):
        seqs = list(seqs)
        seen.append(sorted({int(q.subject) for q in seqs}))
        return tune_filter_params(seqs, **kw)

    monkeypatch.setattr(run_module, "tune_filter_params", spy)
    r = evaluate_dataset(ds, methods=("raw", "kf", "tkf"), cross_subject=True, tune_filters=True,
                         out_dir=tmp_path / "rep", log=lambda *a: None)
    # one tuning per fold, each on the two other subjects: never the held-out one
    assert sorted(seen) == [[1, 2], [1, 3], [2, 3]]
    seqs = list(open_dataset(ds))
    for s in (1, 2, 3):
        chosen = r["per_subject"][f"S{s:02d}"]["filter_params"]
        again = tune_filter_params([q for q in seqs if q.subject != s], metric="mpjpe_mm")
        assert {k: chosen[k] for k in ("q", "r", "tkf_c")} == {k: again[k]
                                                              for k in ("q", "r", "tkf_c")}
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "**tuned per fold** (nested)" in md and "- S01: q = " in md
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["per_subject"]["S02"]["filter_params"]["grid"]["tkf_c"] == [0.05, 0.25, 1.0]
    # the folds' methods ran with their own choice: S01's kf is the KF with S01's parameters
    p = r["per_subject"]["S01"]["filter_params"]
    s01 = open_dataset(ds)["S01_A01_R01"]
    want = kalman.kf(s01.positions, fps=FPS, q=p["q"], r=p["r"], mask=s01.mask)
    from mhad_ext.algorithms.metrics import mpjpe_mm
    assert r["per_subject"]["S01"]["methods"]["kf"]["mpjpe_mm"] == pytest.approx(
        mpjpe_mm(want, s01.reference_positions))
    assert main(["evaluate", str(ds), "--tune-filters", "--out", str(tmp_path / "x")]) == 2


# --- 8. the metric each paper table uses ----------------------------------------------------

def test_the_gap_to_the_paper_is_in_the_metric_its_corrupted_column_matches():
    ref = _walk()
    x = ref + np.random.default_rng(5).normal(0, 100, ref.shape)
    r = score([_item(x, ref, {"raw": x})], MHAD16)
    awgn = render_report(r, title="t", condition="awgn100", skipped={}, skeleton=MHAD16,
                         n_sequences=1, n_frames=len(x))
    row = next(line for line in awgn.split("## Table 2")[1].splitlines()
               if line.startswith("| raw |"))
    assert "gap (RMSE − paper)" in awgn and "world-frame **RMSE**" in awgn
    assert row.split(" | ")[6] == f"{r['raw']['rmse_coord_mm'] / 10 - 9.9:+.2f}"
    mhad = render_report(r, title="t", condition="mhad", skipped={}, skeleton=MHAD16,
                         n_sequences=1, n_frames=len(x))
    row = next(line for line in mhad.split("## Table 2")[1].splitlines()
               if line.startswith("| raw |"))
    assert "gap (MPJPE − paper)" in mhad
    assert row.split(" | ")[6] == f"{r['raw']['mpjpe_mm'] / 10 - 8.4:+.2f}"


def test_the_papers_tkf_a_gap_is_on_the_row_the_notes_name():
    # the notes: the paper's TKF-A (4.1 cm, MHAD) compares with tkf-a-bones (paper protocol)
    ref = _walk()
    rng = np.random.default_rng(6)
    out = {"raw": ref + rng.normal(0, 60, ref.shape), "tkf-a": ref + rng.normal(0, 40, ref.shape),
           "tkf-a-bones (paper protocol)": ref + rng.normal(0, 25, ref.shape)}
    r = score([_item(out["raw"], ref, out)], MHAD16)
    md = render_report(r, title="t", condition="mhad", skipped={}, skeleton=MHAD16,
                       n_sequences=1, n_frames=len(ref))
    rows = {line.split(" | ")[0][2:]: line.split(" | ")
            for line in md.split("## Table 2")[1].split("\n\n")[1].splitlines()[2:]}
    named = rows["tkf-a-bones (paper protocol)"]
    mpjpe_cm = np.linalg.norm(out["tkf-a-bones (paper protocol)"] - ref, axis=-1).mean() / 10
    assert named[5:7] == ["4.1", f"{mpjpe_cm - 4.1:+.2f}"]            # independent MPJPE
    assert rows["tkf-a"][5:7] == ["→ tkf-a-bones (paper protocol)", "–"]
    assert rows["raw"][5] == "8.4"
    # without the protocol rows the paper's TKF-A stays beside our tkf-a
    del out["tkf-a-bones (paper protocol)"]
    plain = render_report(score([_item(out["raw"], ref, out)], MHAD16), title="t",
                          condition="mhad", skipped={}, skeleton=MHAD16, n_sequences=1,
                          n_frames=len(ref))
    assert any(line.startswith("| tkf-a |") and " | 4.1 | " in line
               for line in plain.splitlines())


# --- 9. both bone length definitions -------------------------------------------------------

def test_both_bone_length_errors_are_reported():
    ref = _walk()
    x = ref + np.random.default_rng(6).normal(0, 40, ref.shape)
    r = score([_item(x, ref, {"raw": x})], MHAD16)["raw"]
    assert r["bone_error_mean_mm"] < r["bone_error_mm"]            # jitter averages out
    md = render_report({"raw": r}, title="t", condition="mhad", skipped={}, skeleton=MHAD16,
                       n_sequences=1, n_frames=len(x))
    table3 = md.split("## Table 3")[1]
    assert "| method | per frame | of the mean length | paper (MHAD) |" in table3
    assert "neither reproduces its D-Mocap figure" in table3
    assert f"| raw | {r['bone_error_mm'] / 10:.2f} | {r['bone_error_mean_mm'] / 10:.2f} | 2.7 |" \
        in table3


# --- 10. a robust hip height ---------------------------------------------------------------

def test_the_hip_height_is_measured_on_the_smoothed_input_not_the_noisy_one():
    pytest.importorskip("torch", reason="PyTorch is the optional extra mhad-ext[enhance]")
    from helpers import TINY_AE
    from motions import walking_figure as synthetic_motion
    from motions import walking_windows as training_windows

    from mhad_ext.methods.ae_network import hip_height_mm
    from mhad_ext.methods.ae_train import train_autoencoder
    from mhad_ext.methods.autoencoder import reconstruct
    from mhad_ext.methods.latent import ae_only, robust_hip_height_mm

    model = train_autoencoder(training_windows(n=8), "mhad16", **{**TINY_AE, "epochs": 2})
    clean = synthetic_motion(300, np.random.default_rng(7), walk_mm_s=400)
    noisy = clean + np.random.default_rng(8).normal(0, 100, clean.shape)
    true = hip_height_mm(clean, MHAD16)
    assert hip_height_mm(noisy, MHAD16) > 1.07 * true                   # noise lengthens legs
    robust = robust_hip_height_mm(noisy, None, model, fps=FPS, q=3e6, r=1e4)
    assert robust == pytest.approx(true, rel=0.03)
    np.testing.assert_array_equal(
        ae_only(noisy, None, model, hip_filter={"fps": FPS, "q": 3e6, "r": 1e4}),
        reconstruct(model, noisy, hip_height_mm=robust))
    ctx = MethodContext(FPS, MHAD16, models={"ae": model}, params={"q": 3e6, "r": 1e4})
    np.testing.assert_array_equal(METHODS["ae"].run(noisy, np.ones(noisy.shape[:2], bool), ctx),
                                  reconstruct(model, noisy, hip_height_mm=robust))


# --- 11. derived joints are not scored ----------------------------------------------------

def test_the_phantom_is_never_scored():
    ref = _walk(joints=22)
    est = ref + np.random.default_rng(9).normal(0, 20, ref.shape)
    est[:, 0] += 500.0                                                  # a phantom far off
    r = score([_item(est, ref, {"m": est})], CMU21P)["m"]
    real = score([_item(est[:, 1:], ref[:, 1:], {"m": est[:, 1:]})],
                 type(CMU21P)("CMU21", CMU21P.joint_names[1:],
                              tuple(p - 1 for p in CMU21P.parents[1:])))["m"]
    assert np.isnan(r["per_joint_mpjpe_mm"][0])
    for key in ("mpjpe_mm", "rmse_coord_mm", "bone_error_mm", "coverage", "mpjpe_rootrel_mm"):
        assert r[key] == pytest.approx(real[key]), key
    md = render_report({"m": r}, title="t", condition="awgn100", skipped={}, skeleton=CMU21P,
                       n_sequences=1, n_frames=len(est))
    assert "(Phantom derived from the others, so never scored)" in md
    assert "| Phantom | – |" in md
