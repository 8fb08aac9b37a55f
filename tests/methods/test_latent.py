"""The latent-space paradigms: AE only, KF-A / TKF-A (only the hidden units move, toward the
filter's output, optionally keeping bone lengths) and TKF-R (the autoencoder fills drop-out gaps,
then the TKF). A tiny model trained on the walking figure of tests/motions.py."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason='PyTorch is the optional extra mhad-ext[enhance]')

from helpers import batched_equals_alone  # noqa: E402
from motions import walking_figure  # noqa: E402

from mhad_ext.algorithms.metrics import bone_length_error_mm, mpjpe_mm  # noqa: E402
from mhad_ext.core.skeletons import MHAD16  # noqa: E402
from mhad_ext.methods.autoencoder import reconstruct  # noqa: E402
from mhad_ext.methods.kalman import kf, tkf  # noqa: E402
from mhad_ext.methods.latent import (  # noqa: E402
    ae_only,
    assisted,
    kf_a,
    refined,
    tkf_a,
    tkf_r,
)

FPS = 30.0
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model(tiny_ae_model):
    return tiny_ae_model


@pytest.fixture(scope="module")
def motion():
    """A clean test motion (not a training window) and a noisy copy, σ = 40 mm per axis."""
    clean = walking_figure(240, np.random.default_rng(11), walk_mm_s=500)
    noisy = clean + np.random.default_rng(12).normal(0, 40, clean.shape)
    return clean, noisy


@pytest.mark.slow
def test_assisted_toward_the_clean_motion_gets_closer_than_the_autoencoder(model, motion):
    clean, noisy = motion
    ae = ae_only(noisy, None, model)
    out = assisted(noisy, None, model, clean)
    assert out.shape == clean.shape and np.isfinite(out).all()
    e_ae, e_out = mpjpe_mm(ae, clean), mpjpe_mm(out, clean)
    assert e_out < 0.6 * e_ae, (e_ae, e_out)
    more = assisted(noisy, None, model, clean, iterations=120)             # more steps: closer
    assert mpjpe_mm(more, clean) < e_out


def test_zero_iterations_is_the_autoencoder(model, motion):
    _, noisy = motion
    h = 830.0
    np.testing.assert_array_equal(assisted(noisy, None, model, noisy, iterations=0,
                                           hip_height_mm=h),
                                  ae_only(noisy, None, model, hip_height_mm=h))


def test_bone_length_term_reduces_bone_length_error(model, motion):
    clean, noisy = motion
    target = tkf(noisy, fps=FPS, adaptive=True)
    true_lengths = MHAD16.bone_lengths_mm(clean[0])                        # rigid figure
    plain = assisted(noisy, None, model, target, iterations=60)
    bones = assisted(noisy, None, model, target, iterations=60, bone_weight=1.0,
                     bone_lengths_mm=true_lengths)
    e_plain = bone_length_error_mm(plain, clean, MHAD16)
    e_bones = bone_length_error_mm(bones, clean, MHAD16)
    assert e_bones < 0.8 * e_plain, (e_plain, e_bones)
    default = assisted(noisy, None, model, target, iterations=60, bone_weight=1.0)
    assert not np.array_equal(default, plain)        # default lengths: the training skeleton's
    with pytest.raises(ValueError, match="15 values"):
        assisted(noisy, None, model, target, bone_weight=1.0, bone_lengths_mm=np.ones(3))


def test_only_the_hidden_units_change(model, motion):
    clean, noisy = motion
    before = {k: v.clone() for k, v in model.network.state_dict().items()}
    model.network.train()                                                  # left as it was found
    assisted(noisy, None, model, clean, bone_weight=0.5)
    assert model.network.training
    model.network.eval()
    for k, v in model.network.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert all(p.grad is None for p in model.network.parameters())


@pytest.mark.parametrize("n_frames", [7, 1000])
def test_assisted_any_length(model, n_frames):
    clean = walking_figure(n_frames, np.random.default_rng(13), walk_mm_s=500)
    noisy = clean + np.random.default_rng(14).normal(0, 40, clean.shape)
    out = tkf_a(noisy, None, model, fps=FPS)
    assert out.shape == (n_frames, 16, 3) and np.isfinite(out).all()


def test_refined_fills_drop_out_gaps(model, motion):
    clean, _ = motion
    rng = np.random.default_rng(15)
    mask = rng.random(clean.shape[:2]) > 0.25                              # 25 % drop-out
    mask[:, 0] = True
    gappy = np.where(mask[..., None], clean, np.nan)
    out = refined(gappy, mask, model, tkf_params={"fps": FPS, "adaptive": True})
    assert np.isfinite(out).all()
    gaps = ~mask
    # the gaps are filled about as well as the autoencoder reconstructs the complete motion
    ae_error = mpjpe_mm(reconstruct(model, clean), clean)
    gap_error = np.linalg.norm(out - clean, axis=-1)[gaps].mean()
    assert gap_error < 1.3 * ae_error, (gap_error, ae_error)
    np.testing.assert_allclose(out, tkf(ae_only(gappy, mask, model, hip_filter={"fps": FPS}),
                                        fps=FPS, adaptive=True))
    with pytest.raises(ValueError, match="fps"):
        refined(gappy, mask, model, tkf_params={})


def test_wrappers_run_the_named_filter(model, motion):
    _, noisy = motion
    mask = np.ones(noisy.shape[:2], bool)
    mask[100:110, 3] = False
    np.testing.assert_array_equal(
        kf_a(noisy, mask, model, fps=FPS, q=1e6, r=900.0, iterations=5),
        assisted(noisy, mask, model, kf(noisy, fps=FPS, q=1e6, r=900.0, mask=mask),
                 iterations=5))
    np.testing.assert_array_equal(
        tkf_a(noisy, mask, model, fps=FPS, iterations=5),
        assisted(noisy, mask, model, tkf(noisy, fps=FPS, adaptive=True, mask=mask),
                 iterations=5))
    np.testing.assert_array_equal(      # the hip height from the smoothed input (issue 16)
        tkf_r(noisy, mask, model, fps=FPS, adaptive=False),
        tkf(ae_only(noisy, mask, model, hip_filter={"fps": FPS}), fps=FPS))
    with pytest.raises(ValueError, match="same frames"):
        assisted(noisy, None, model, noisy[:10])


def test_refined_can_keep_the_measured_samples(model, motion):
    clean, _ = motion
    mask = np.random.default_rng(16).random(clean.shape[:2]) > 0.5
    mask[:, 0] = True
    gappy = np.where(mask[..., None], clean, np.nan)
    params = {"fps": FPS, "r": 100.0, "adaptive": False}
    kept = refined(gappy, mask, model, tkf_params=params, keep_observed=True)
    np.testing.assert_allclose(kept, tkf(np.where(mask[..., None], clean,
                                                  ae_only(gappy, mask, model,
                                                          hip_filter=params)), **params))
    # measured exactly, so keeping them beats handing the TKF the reconstruction everywhere
    plain = refined(gappy, mask, model, tkf_params=params)
    assert mpjpe_mm(kept, clean) < 0.8 * mpjpe_mm(plain, clean)


def test_methods_run_on_the_phantom_layout_with_the_phantom_under_their_root(model, motion):
    from mhad_ext.core.skeletons import MHAD16P
    from mhad_ext.methods.latent import on_data_joints

    _, noisy = motion
    phantom = np.concatenate([noisy[:, :1] * [1, 0, 1], noisy], axis=1)    # (T, 17, 3)
    mask = np.ones(phantom.shape[:2], bool)
    mask[5:9, 0] = False
    out = on_data_joints(ae_only, phantom, mask, model, MHAD16P.joint_names)
    np.testing.assert_array_equal(out[:, 1:], ae_only(noisy, None, model))
    np.testing.assert_array_equal(out[:, 0, [0, 2]], out[:, 1, [0, 2]])    # under the root
    assert np.all(out[:, 0, 1] == 0.0)                                     # on the input's floor
    raised = phantom + [0.0, 25.0, 0.0]
    assert np.all(on_data_joints(ae_only, raised, mask, model, MHAD16P.joint_names)[:, 0, 1]
                  == 25.0)
    target = kf(noisy, fps=FPS)
    ph_target = np.concatenate([phantom[:, :1], target], axis=1)
    np.testing.assert_array_equal(
        on_data_joints(assisted, phantom, mask, model, MHAD16P.joint_names, ph_target,
                       iterations=3)[:, 1:], assisted(noisy, None, model, target, iterations=3))
    np.testing.assert_array_equal(on_data_joints(ae_only, noisy, None, model, MHAD16.joint_names),
                                  ae_only(noisy, None, model))
    with pytest.raises(ValueError, match="phantom layout"):
        on_data_joints(ae_only, noisy[:, :10], None, model, MHAD16.joint_names[:10])


def test_evaluate_methods_use_the_same_filter_parameters_as_tkf(model, motion):
    """tkf-a / tkf-r in mhad_ext.evaluation take q, r and the TKF limits from the same
    parameters as the tkf method, so a report never compares filters set up differently."""
    from mhad_ext.evaluation import METHODS as EVAL
    from mhad_ext.evaluation import MethodContext
    from mhad_ext.methods.kalman import AdaptiveLimits

    _, noisy = motion
    mask = np.ones(noisy.shape[:2], bool)
    params = {"q": 1e6, "r": 900.0, "tkf_c": 2.0, "tkf_window_frames": 40}
    ctx = MethodContext(FPS, MHAD16, models={"ae": model}, params=params)
    limits = AdaptiveLimits(c=2.0, window_frames=40)
    np.testing.assert_array_equal(EVAL["tkf"].run(noisy, mask, ctx),
                                  tkf(noisy, fps=FPS, q=1e6, r=900.0, adaptive=limits, mask=mask))
    np.testing.assert_array_equal(EVAL["tkf-a"].run(noisy, mask, ctx),
                                  tkf_a(noisy, mask, model, fps=FPS, q=1e6, r=900.0,
                                        adaptive=limits))
    np.testing.assert_array_equal(EVAL["tkf-r"].run(noisy, mask, ctx),
                                  tkf_r(noisy, mask, model, fps=FPS, q=1e6, r=900.0,
                                        adaptive=limits))
    gappy = mask.copy()
    gappy[::3, 5] = False
    np.testing.assert_array_equal(EVAL["tkf-r-keep"].run(noisy, gappy, ctx),
                                  tkf_r(noisy, gappy, model, fps=FPS, q=1e6, r=900.0,
                                        adaptive=limits, keep_observed=True))
    default = MethodContext(FPS, MHAD16, models={"ae": model})
    assert not np.array_equal(EVAL["tkf-a"].run(noisy, mask, default),
                              EVAL["tkf-a"].run(noisy, mask, ctx))


def test_long_input_gaps_are_missing_in_the_latent_methods_output(model, motion):
    """The autoencoder fills every gap; over a gap longer than max_gap_s (1 s of one joint at
    30 Hz) KF-A, TKF-A and TKF-R, and every autoencoder method run by the evaluation, give no
    output, while a 0.2 s gap is bridged."""
    from mhad_ext.evaluation import MethodContext, run_methods

    _, noisy = motion
    mask = np.ones(noisy.shape[:2], bool)
    mask[100:130, 3] = False                 # 1 s
    mask[100:106, 5] = False                 # 0.2 s
    x = np.where(mask[..., None], noisy, np.nan)
    for fn in (kf_a, tkf_a, tkf_r):
        kw = {"iterations": 3} if fn is not tkf_r else {}
        out = fn(x, mask, model, fps=FPS, **kw)
        assert np.isnan(out[100:130, 3]).all() and np.isfinite(out[100:106, 5]).all(), fn
        assert np.isfinite(fn(x, mask, model, fps=FPS, max_gap_s=None, **kw)).all(), fn
    outputs, _, skipped = run_methods(x, mask, MethodContext(FPS, MHAD16, models={"ae": model}),
                                      ["ae", "kf-a", "tkf-a", "tkf-r", "tkf-r-keep"])
    assert not skipped and set(outputs) == {"ae", "kf-a", "tkf-a", "tkf-r", "tkf-r-keep"}
    for name, out in outputs.items():
        assert np.isnan(out[100:130, 3]).all() and np.isfinite(out[100:106, 5]).all(), name
        assert np.isfinite(np.delete(out, 3, axis=1)).all(), name


@pytest.fixture(scope="module")
def takes():
    """Takes of many lengths (odd, even, shorter than the filter width, longer than a batch of
    300 frames), 10 % missing."""
    xs, masks = [], []
    for k, n in enumerate([7, 40, 41, 120, 239, 240, 333, 480]):
        clean = walking_figure(n, np.random.default_rng(20 + k), walk_mm_s=500)
        mask = np.random.default_rng(60 + k).random(clean.shape[:2]) > 0.1
        mask[:, 0] = True
        xs.append(clean + np.random.default_rng(40 + k).normal(0, 40, clean.shape))
        masks.append(mask)
    return xs, masks


@pytest.mark.slow
@pytest.mark.parametrize("bone_weight", [0.0, 1.0])
def test_assisted_many_equals_one_call_per_sequence(model, takes, bone_weight):
    """The batched latent optimisation (short takes padded together, issue 14) solves each
    take's own problem: in float64 arithmetic it equals one call per take within 1e-6 mm, for
    every grouping of the takes. In float32 (the models' own) the same sums are grouped
    differently by the BLAS kernels for different batch shapes, and 50 Adam steps carry that
    rounding to at most a few 1e-4 mm here (float32 resolves about 1e-4 mm at 1 m); the check
    there is 0.01 mm."""
    import copy

    from mhad_ext.methods.latent import assisted_many

    xs, masks = takes
    targets = [tkf(x, fps=FPS, adaptive=True, mask=m) for x, m in zip(xs, masks)]
    model64 = copy.deepcopy(model)
    model64.network.double()
    for m, atol in ((model64, 1e-6), (model, 1e-2)):
        one = [assisted(x, mask, m, t, bone_weight=bone_weight)
               for x, mask, t in zip(xs, masks, targets)]
        for batch_frames in (300, 16384):                # 6 batches, and 1
            many = assisted_many(xs, masks, m, targets, bone_weight=bone_weight,
                                 batch_frames=batch_frames)
            for a, b in zip(one, many):
                np.testing.assert_allclose(b, a, rtol=0, atol=atol)
    # the padded steps really moved the codes: the result is not the input's decoding
    zero = assisted_many(xs, masks, model, targets, iterations=0)
    assert min(np.abs(a - b).max() for a, b in zip(zero, many)) > 1.0


def test_assisted_many_checks_its_lists(model, takes):
    from mhad_ext.methods.latent import assisted_many

    xs, masks = takes
    with pytest.raises(ValueError, match="2 inputs, 1 masks and 2 targets"):
        assisted_many(xs[:2], masks[:1], model, xs[:2])


@pytest.mark.parametrize("width", [25, 15])
def test_block_decoder_is_the_transposed_convolution(width):
    """The FFT decoder of the latent loop (time-major: units (S, H) → motion (2S, C)) against
    PyTorch's own stride-2 transposed convolution of the channel-major units, values and
    gradient, for the paper's filter width and an odd padding, at lengths shorter than, equal
    to and longer than one block, with full blocks and with blocks sized to the take (and to a
    shorter one, so a longer take needs more of them). Tolerance: 1e-5 of the output's scale in
    float32, 1e-10 in float64 (FFT rounding, not an approximation)."""
    from mhad_ext.methods.autoencoder import ConvAutoencoder
    from mhad_ext.methods.latent import DECODE_FFT_FRAMES, BlockDecoder

    torch.manual_seed(0)
    net = ConvAutoencoder(51, 32, width)
    kernel = net.unpooled_kernel().detach()
    block = BlockDecoder(kernel, width // 2).block
    for dtype, rel in ((torch.float32, 1e-5), (torch.float64, 1e-10)):
        k = kernel.to(dtype)
        for s in (1, 6, block, block + 1, DECODE_FFT_FRAMES, 3 * block + 5):
            units = torch.rand(s, 32, dtype=dtype, requires_grad=True)
            ref = torch.nn.functional.conv_transpose1d(units.T[None], k, stride=2,
                                                       padding=width // 2)[0].T
            weights = torch.randn_like(ref)
            g_ref, = torch.autograd.grad((ref * weights).sum(), units)
            for decode in (BlockDecoder(k, width // 2), BlockDecoder(k, width // 2, s),
                           BlockDecoder(k, width // 2, 7)):
                got = decode(units)
                assert got.shape == ref.shape == (2 * s, 51)
                scale = ref.abs().max().item()
                assert (got - ref).abs().max().item() <= rel * scale, (dtype, s, decode.n_fft)
                g_got, = torch.autograd.grad((got * weights).sum(), units)
                assert (g_got - g_ref).abs().max().item() <= rel * g_ref.abs().max().item()


def test_block_decoder_reach_keeps_takes_in_one_stream_apart():
    """Two takes laid end to end with ``reach`` units between them decode, each in its own
    frames, as each alone (the stream that assisted_many optimises); one unit fewer and the
    output of at least one of them reads the other's units."""
    from mhad_ext.methods.autoencoder import ConvAutoencoder
    from mhad_ext.methods.latent import BlockDecoder

    torch.manual_seed(1)
    for width in (25, 15, 9):
        kernel = ConvAutoencoder(51, 16, width).unpooled_kernel().detach().double()
        dec = BlockDecoder(kernel, width // 2)

        def alone(u, kernel=kernel, width=width):
            return torch.nn.functional.conv_transpose1d(u.T[None], kernel, stride=2,
                                                        padding=width // 2)[0].T

        a, b = torch.rand(40, 16, dtype=torch.float64), torch.rand(33, 16, dtype=torch.float64)
        for gap, apart in ((dec.reach, True), (dec.reach - 1, False)):
            stream = torch.cat([a, torch.zeros(gap, 16, dtype=a.dtype), b])
            y = dec.decode(stream)
            same = (torch.allclose(y[:80], alone(a), atol=1e-10)
                    and torch.allclose(y[2 * (40 + gap):], alone(b), atol=1e-10))
            assert same == apart, (width, gap)


def test_block_decoder_sizes_its_blocks_to_the_take():
    """Blocks sized to a take: the fewest FFTs of at most DECODE_FFT_FRAMES, each the shortest
    length of only the factors 2, 3 and 5 (fast FFTs) that holds the take's share and the
    kernel's overlap, so a short take or one just over a block is not padded to full blocks."""
    from mhad_ext.methods.autoencoder import ConvAutoencoder
    from mhad_ext.methods.latent import DECODE_FFT_FRAMES, BlockDecoder

    kernel = ConvAutoencoder(51, 8, 25).unpooled_kernel().detach()
    full = BlockDecoder(kernel, 12)
    overlap = full.taps - 1
    assert full.n_fft == DECODE_FFT_FRAMES
    for units in (1, 30, 50, full.block - 1, full.block, full.block + 1, 3 * full.block + 5):
        n_blocks = -(-units // full.block)
        need = -(-units // n_blocks) + overlap
        smooth = [n for n in range(need, DECODE_FFT_FRAMES + 1)
                  if n // (2 ** _power(n, 2) * 3 ** _power(n, 3) * 5 ** _power(n, 5)) == 1]
        sized = BlockDecoder(kernel, 12, units)
        assert sized.n_fft == smooth[0], units
        assert n_blocks * sized.block >= units
    assert BlockDecoder(kernel, 12, 50).n_fft == 64            # 50 + 12 = 62 → 64, not 128
    assert BlockDecoder(kernel, 12, full.block + 1).n_fft == 72  # two blocks of 59 + 12 → 72


def _power(n: int, p: int) -> int:
    """The exponent of the prime p in n."""
    k = 0
    while n % p == 0:
        n //= p
        k += 1
    return k


@pytest.mark.parametrize("tobit", [False, True])
def test_filter_targets_equal_one_filter_call_per_take(takes, tobit):
    """KF-A's and TKF-A's targets are filtered many takes at once (issue 26.3): each take's
    target is the filter of that take alone (within 1e-9 mm), with its own mask, its own
    parameters (two values of r here, so two groups) and its own gap rule (a final gap longer
    than 0.5 s on one take, which the padding of a shorter take must not lengthen)."""
    from mhad_ext.methods.kalman import filter_many

    xs, masks = [x.copy() for x in takes[0]], [m.copy() for m in takes[1]]
    xs[3][60:64, 2] = np.nan                  # NaN samples as well as masked ones
    masks[6][-20:, 4] = False                 # 20 frames at 30 Hz: blanked by max_gap_s
    filters = [{"fps": FPS, "r": 1600.0 if i % 2 else 900.0} for i in range(len(xs))]
    got = filter_many(xs, masks, filters, tobit=tobit)
    for x, mask, f, y in zip(xs, masks, filters, got):
        one = tkf(x, mask=mask, adaptive=True, **f) if tobit else kf(x, mask=mask, **f)
        # bit for bit on the AMD EPYC / OpenBLAS machine it was written on; the batch's other
        # array shapes may round the last bits differently elsewhere, hence 1e-9 mm
        assert np.array_equal(np.isnan(y), np.isnan(one))
        assert np.nanmax(np.abs(y - one)) < 1e-9
    assert np.isnan(got[6][-20:, 4]).all() and np.isfinite(got[6][-21, 4]).all()


@pytest.mark.parametrize("name", ["tkf-r", "tkf-r-keep"])
def test_tkf_r_of_many_takes_equals_one_call_per_take(model, takes, name):
    """evaluate runs TKF-R's filter of many takes in one call per group of equal parameters
    (latent.refined_many): each output equals the method on that take alone within 1e-9 mm,
    with the same missing samples (two values of r here, so two groups; one take with a final
    gap longer than 0.5 s, which is missing in both)."""
    from mhad_ext.methods.registry import METHODS, MethodContext

    m = METHODS[name]
    xs, masks = list(takes[0]), [k.copy() for k in takes[1]]
    masks[5][-20:, 4] = False                 # 20 frames at 30 Hz: longer than max_gap_s
    ctxs = [MethodContext(fps=FPS, skeleton=MHAD16, models={"ae": model},
                          params={"r": 1600.0 if i % 2 else 900.0}) for i in range(len(xs))]
    many = batched_equals_alone(m, xs, masks, ctxs)
    assert np.isnan(many[5][-20:, 4]).all() and np.isfinite(many[5][-21, 4]).all()


def test_the_reconstruction_is_made_once_for_ae_and_tkf_r(model, motion, monkeypatch):
    """ae, tkf-r and tkf-r-keep decode the same network reconstruction of the input: it is
    made once per sequence (issue 26.3), and each output is bit for bit the method's own
    function called alone (ae-tkf-root adds another root path, so it has its own)."""
    from mhad_ext.methods import latent
    from mhad_ext.methods.registry import MethodContext, run_methods

    _, noisy = motion
    calls = []
    network = latent.reconstruct
    monkeypatch.setattr(latent, "reconstruct", lambda *a, **k: calls.append(1) or network(*a, **k))
    ctx = MethodContext(fps=FPS, skeleton=MHAD16, models={"ae": model})
    out, _, skipped = run_methods(noisy, np.ones(noisy.shape[:2], bool), ctx,
                                  ["ae", "tkf-r", "tkf-r-keep", "ae-tkf-root"])
    assert not skipped and len(calls) == 2
    hip = {"fps": FPS, "q": ctx.param("q"), "r": ctx.param("r")}
    np.testing.assert_array_equal(out["ae"], ae_only(noisy, None, model, hip_filter=hip))
    for name, keep in (("tkf-r", False), ("tkf-r-keep", True)):
        np.testing.assert_array_equal(out[name], tkf_r(noisy, None, model, fps=FPS, q=hip["q"],
                                                       r=hip["r"], keep_observed=keep))
    from mhad_ext.methods.adapters_ae import ae

    mine = ae(noisy, None, ctx)                 # a caller's change reaches no other method
    mine[:] = 0.0
    np.testing.assert_array_equal(ae(noisy, None, ctx), out["ae"])


def test_the_hip_height_is_measured_once_per_sequence_for_every_method(model, motion,
                                                                       monkeypatch):
    """ae, ae-tkf-root, tkf-r and tkf-r-keep scale the subject by the hip height of the
    smoothed input: it is computed once per sequence (issue 14), with the same outputs as
    each method measuring it itself, and again for another input given the same context."""
    from mhad_ext.methods import latent
    from mhad_ext.methods.registry import MethodContext, run_methods

    _, noisy = motion
    calls = []
    measure = latent.robust_hip_height_mm
    monkeypatch.setattr(latent, "robust_hip_height_mm",
                        lambda *a, **k: calls.append(1) or measure(*a, **k))
    ctx = MethodContext(fps=FPS, skeleton=MHAD16, models={"ae": model})
    names = ["ae", "ae-tkf-root", "tkf-r", "tkf-r-keep"]
    out, _, skipped = run_methods(noisy, np.ones(noisy.shape[:2], bool), ctx, names)
    assert not skipped and len(calls) == 1
    hip = {"fps": FPS, "q": ctx.param("q"), "r": ctx.param("r")}
    np.testing.assert_array_equal(out["ae"], ae_only(noisy, None, model, hip_filter=hip))
    np.testing.assert_array_equal(out["tkf-r"], tkf_r(noisy, None, model, fps=FPS,
                                                      q=hip["q"], r=hip["r"]))
    other = noisy[::-1].copy()
    calls.clear()
    out2, _, _ = run_methods(other, np.ones(noisy.shape[:2], bool), ctx, ["ae"])
    assert len(calls) == 1
    np.testing.assert_array_equal(out2["ae"], ae_only(other, None, model, hip_filter=hip))
