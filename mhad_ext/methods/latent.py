"""The paper's autoencoder paradigms (docs/formats.md §5): AE only, KF-/TKF-assisted (KF-A, TKF-A) and
TKF-refined (TKF-R). Needs PyTorch (``pip install "mhad-ext[enhance]"``).

    model = MotionModel.load("mhad16.pt", skeleton="mhad16")
    out_mm = tkf_a(dmocap_mm, mask, model, fps=30.0)          # (T, J, 3) float64 mm
    out_mm = tkf_r(dmocap_mm, mask, model, fps=30.0)

- :func:`ae_only`: the autoencoder's reconstruction (:func:`~.autoencoder.reconstruct`).
- :func:`assisted` (KF-A / TKF-A): the input is encoded, then **only the hidden units** are
  optimised with Adam so that the decoded motion approaches ``target`` (the KF or TKF output of
  the same input), optionally with a bone-length term; the result is decoded. Starting from the
  input's code and stopping after a fixed number of steps keeps the result on the
  autoencoder's motion manifold and near the input's code, between the autoencoder's and the
  filter's answers; the network's weights are never changed.
- :func:`refined` (TKF-R, for drop-out): the autoencoder first (it fills the gaps), then the TKF
  on its output.
- :func:`kf_a`, :func:`tkf_a`, :func:`tkf_r`: the same with the filter run here, from its
  parameters (``fps``, ``q``, ``r``, ``adaptive``, ``rts``); :mod:`mhad_ext.methods.registry` names them for the evaluation.

**Objective of** :func:`assisted`, over the hidden units h (256 × T/2), in mm²::

    E(h) = mean over valid target entries of (p(h) − target)²
           + bone_weight · mean over frames and bones of (|p_c(h) − p_parent(h)| − L)²

p(h) is the decoded motion in the subject's mm (the model frame's scaling undone). The first
term is computed in the model frame, where it is the same distance times a constant (the frame
is isotropic), divided back to mm². The bone lengths L default to the training skeleton's median
bone lengths scaled to the subject's hip height (:meth:`MotionModel.reference_bone_lengths_mm`);
pass the subject's own (e.g. the median mocap bone lengths of a calibration trial) when known.
After every Adam step h is projected onto h ≥ 0, the range of the encoder's ReLU, so the code
stays one that the encoder could have produced.

**Frames**: the target is put into the model frame centred on its *own* horizontal root path and
the output gets that path back, so TKF-A's root moves like the filter's root (the network does
not model the horizontal root path, :mod:`~.autoencoder`). The hip height that scales the
subject is, by default, measured on the target, the cleaner of the two signals (noise lengthens
measured bones); the input is encoded at the same scale.

**Defaults** (``iterations = 50``, ``lr = 0.01``, no bone term): each Adam step costs one decode
and its gradient. A whole sequence is optimised as one batch (one code for the sequence,
256 × T/2 units), not frame by frame, and :func:`assisted_many` (what ``mhad_ext evaluate``
calls) optimises many short takes in one Adam loop, end to end in one stream of hidden units,
each on its own objective, because a step's fixed cost dominates a 200-frame take (speed:
bench/README.md, bench/bench_latent.py).
Step size and count were chosen on the published front D-Mocap of subject 2 (11,917 frames)
with a model trained on CMU + subject 2 mocap (experiments/eval_latent_published.py), never on
subject 1 (the grid: docs/releases.md). The bone term helps most. The current figures,
cross-subject, are in docs/results.md (experiments/eval_latent_published.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
import torch
from scipy.fft import next_fast_len

from .ae_network import Frame, fill_gaps, valid_samples
from .autoencoder import (
    MotionModel,
    from_network,
    hip_height_mm_of,
    reconstruct,
    to_network,
)
from .kalman import (
    DEFAULT_MAX_GAP_S,
    DEFAULT_Q_MM2_S3,
    DEFAULT_R_MM2,
    AdaptiveLimits,
    filter_many,
    kf,
    limit_gaps,
    tkf,
)

DEFAULT_ITERATIONS = 50
"""Adam steps on the hidden units in :func:`assisted` (see the module docstring)."""
DEFAULT_LR = 0.01
"""Adam step size on the hidden units (normalised units, which are O(1))."""


def robust_hip_height_mm(x, mask, model: MotionModel, *, fps: float,
                         q: float = DEFAULT_Q_MM2_S3, r: float = DEFAULT_R_MM2, **_) -> float:
    """The subject's hip height [mm] measured on the input smoothed by the constant-velocity
    KF + RTS smoother (:func:`~.kalman.kf` with ``rts=True``, every gap bridged), not on the raw
    input: noise lengthens measured bones, so the median leg length of noisy input is too long
    (:func:`~.ae_network.hip_height_mm`), and the scale that maps the subject onto the training
    skeleton is then too small. Measured against the clean legs on the CMU samples at 30 Hz
    (r = σ², q = 3e6): with the raw input 5–8 % too high at σ = 70 mm and 9–15 % at σ = 100 mm;
    smoothed, −3.5 … +1.1 %. A low percentile of the raw leg length is unbiased at one noise
    level only (the 25th: −1.5 … +0.1 % at 70 mm, +0.2 … +7 % at 100 mm, −1.5 % on the
    published D-Mocap, where the raw median is already within 0.2 %, as is the smoothed one).
    Extra keywords (the filter's others) are ignored. ValueError when the legs have no valid
    frame."""
    x = np.asarray(x, dtype=np.float64)
    smooth = kf(x, fps=fps, q=q, r=r, mask=_mask_or_none(x, mask), rts=True, max_gap_s=None)
    return hip_height_mm_of(smooth, model.skeleton, valid_samples(smooth))


ROOT_PATHS = ("input", "tkf")
"""Where :func:`ae_only` takes the horizontal root path it adds back to the network's output."""


def ae_only(x, mask, model: MotionModel, *, hip_height_mm: float | None = None,
            root_path: str = "input", root_filter: dict | None = None,
            hip_filter: dict | None = None) -> np.ndarray:
    """The autoencoder's reconstruction (T, J, 3) float64 [mm] of x (T, J, 3) mm; NaN or
    ``mask`` False = missing (filled; see :mod:`~.autoencoder`).

    The hip height that scales the subject is ``hip_height_mm`` if given (e.g. from a T-pose),
    else, with ``hip_filter`` (the KF's ``fps``, ``q``, ``r``; what the registered methods pass),
    :func:`robust_hip_height_mm`, else the raw input's (:func:`~.ae_network.hip_height_mm`).

    The network does not model the horizontal root path (the phantom exists so that it learns
    the local body motion, not the translation): it is added back to the output. With
    ``root_path="input"`` (default, the paper does not say otherwise) that is the raw input's
    root, so every joint of the output carries the root's X/Z noise: for white noise of σ per
    coordinate a floor of σ·√(2/3) on the per-coordinate RMSE (82 mm at σ = 100 mm), whatever
    the network does. ``root_path="tkf"`` takes it from :func:`~.kalman.tkf` of the input with
    ``root_filter`` (its keywords, ``fps`` required), as TKF-A takes its target's: the
    ``ae-tkf-root`` method."""
    if root_path not in ROOT_PATHS:
        raise ValueError(f"root_path must be one of {ROOT_PATHS}, got {root_path!r}.")
    if hip_height_mm is None and hip_filter is not None:
        hip_height_mm = robust_hip_height_mm(x, mask, model, **hip_filter)
    root_xz = None
    if root_path == "tkf":
        if not root_filter or "fps" not in root_filter:
            raise ValueError("ae_only: root_path='tkf' needs root_filter with 'fps' (the "
                             "frame rate in Hz) and the TKF's parameters.")
        root = np.asarray(x, dtype=np.float64)[:, :1]
        filtered = tkf(root, mask=_mask_or_none(root, None if mask is None
                                                 else np.asarray(mask)[:, :1]), **root_filter)
        ok = valid_samples(filtered)
        if not ok.any():
            raise ValueError("the TKF of the root has no valid sample, so there is no root "
                             "path to add back.")
        root_xz = fill_gaps(filtered, ok)[:, 0, [0, 2]]
    return reconstruct(model, x, mask, hip_height_mm=hip_height_mm, root_xz_mm=root_xz)


def assisted(x, mask, model: MotionModel, target, *, iterations: int = DEFAULT_ITERATIONS,
             lr: float = DEFAULT_LR, bone_weight: float = 0.0, bone_lengths_mm=None,
             hip_height_mm: float | None = None, project: bool = True) -> np.ndarray:
    """KF-A / TKF-A: decode the hidden units of x, optimised toward ``target`` (module docstring).

    Parameters
    ----------
    x : (T, J, 3) mm, the input (NaN / ``mask`` False = missing); any T ≥ 1.
    target : (T, J, 3) mm, what the decoded motion should approach (the KF or TKF output of x);
        NaN entries are left out of the objective.
    iterations, lr : Adam steps and step size on the hidden units.
    bone_weight : weight of the bone-length term (0 = none), mm² per mm².
    bone_lengths_mm : (n_bones,) target lengths L in ``model.skeleton.bones()`` order; default
        the training skeleton's, scaled to the subject's hip height.
    hip_height_mm : the subject's hip height; default measured on ``target``.
    project : keep h ≥ 0 after each step (default True).

    Returns (T, J, 3) float64 mm. The network's parameters are not modified.
    """
    return assisted_many([x], [mask], model, [target], iterations=iterations, lr=lr,
                         bone_weight=bone_weight, bone_lengths_mm=[bone_lengths_mm],
                         hip_heights_mm=[hip_height_mm], project=project)[0]


DEFAULT_BATCH_FRAMES = 16384
"""Frames whose hidden units :func:`assisted_many` optimises in one Adam loop, the sequences
end to end in one stream. A step's fixed cost (a dozen PyTorch calls) then spreads over many
short takes instead of one; the memory is about 4 kB per frame."""


def assisted_many(xs, masks, model: MotionModel, targets, *,
                  iterations: int = DEFAULT_ITERATIONS, lr: float = DEFAULT_LR,
                  bone_weight: float = 0.0, bone_lengths_mm=None, hip_heights_mm=None,
                  project: bool = True, batch_frames: int = DEFAULT_BATCH_FRAMES) -> list:
    """:func:`assisted` of many sequences, the same result for each as one call per sequence.

    ``xs``, ``masks``, ``targets``: one entry per sequence, as :func:`assisted` takes them
    (``masks`` entries may be None). ``bone_lengths_mm`` and ``hip_heights_mm``: None, or one
    entry (None = the default) per sequence. Consecutive sequences, at most ``batch_frames``
    frames together (a longer one alone), are laid end to end in one stream of hidden units and
    optimised in one Adam loop: each sequence's hidden units see only its own objective (its
    own mean over its valid entries; the units between two sequences are held at the value
    that decodes to nothing and weighted 0), and Adam updates each unit from its own gradient,
    so batching changes the arithmetic's grouping only, not the problem. Returns a list of
    (T, J, 3) float64 mm.
    """
    n = len(xs)
    if not (len(masks) == len(targets) == n):
        raise ValueError(f"assisted_many: {n} inputs, {len(masks)} masks and {len(targets)} "
                         "targets; give one of each per sequence.")
    if int(iterations) != iterations or iterations < 0 or not lr > 0:
        raise ValueError(f"iterations must be an integer ≥ 0 and lr > 0, got {iterations!r}, "
                         f"{lr!r}.")
    lengths = [None] * n if bone_lengths_mm is None else list(bone_lengths_mm)
    hips = [None] * n if hip_heights_mm is None else list(hip_heights_mm)
    net = model.network
    was_training = net.training
    net.eval()
    try:
        problems = [_latent_problem(xs[i], masks[i], model, targets[i], hips[i], lengths[i],
                                    bone_weight > 0) for i in range(n)]
        out: list = [None] * n
        for batch in _consecutive([p.target.shape[1] for p in problems], batch_frames):
            ys = _optimise([problems[i] for i in batch], model, int(iterations), lr,
                           bone_weight, project)
            for i, y in zip(batch, ys):
                out[i] = from_network(model, y, problems[i].frame)
    finally:
        net.train(was_training)
    return out


def _consecutive(lengths, batch_frames: int) -> list[list[int]]:
    """Indices 0, 1, ... in runs whose lengths add up to at most ``batch_frames`` (a longer
    one alone)."""
    groups: list[list[int]] = []
    total = 0
    for i, n in enumerate(lengths):
        if groups and total + n <= batch_frames:
            groups[-1].append(i)
            total += n
        else:
            groups.append([i])
            total = n
    return groups


@dataclass
class _Latent:
    """One sequence's problem of :func:`assisted`, in the model frame."""

    code: torch.Tensor            # (H, T'/2) the input's hidden units, where Adam starts
    target: torch.Tensor          # (C, T') the target
    weight: torch.Tensor          # (C, T') 1 where the target is valid, else 0
    to_mean_mm2: float            # weighted squared error sum → mean over valid entries, mm²
    frame: Frame
    bone_lengths_mm: torch.Tensor | None


def _latent_problem(x, mask, model: MotionModel, target, hip_height_mm, bone_lengths_mm,
                    bone_term: bool) -> _Latent:
    target = np.asarray(target, dtype=np.float64)
    if target.shape != np.shape(x):
        raise ValueError(f"target has shape {target.shape} but x has {np.shape(x)}: the target "
                         "must be the filtered positions of the same frames and joints.")
    t_valid = valid_samples(target)
    if not t_valid[:, 0].any():
        raise ValueError("the target's root has no valid sample; the target is centred on it.")
    if hip_height_mm is None:
        hip_height_mm = hip_height_mm_of(target, model.skeleton, t_valid)
    t_in, frame = to_network(model, target, t_valid, hip_height_mm=hip_height_mm)
    x_in, _ = to_network(model, x, mask, hip_height_mm=hip_height_mm)
    weight = np.repeat(np.concatenate([np.ones((len(t_valid), 1), bool), t_valid], axis=1),
                       3, axis=1).T.astype(np.float32)                     # (C, T)
    if weight.shape[1] % 2:
        weight = np.concatenate([weight, np.zeros((weight.shape[0], 1), np.float32)], axis=1)
    to_mm2 = (model.std_mm / frame.scale) ** 2                            # model frame → mm²
    lengths = None
    if bone_term:
        n_bones = len(model.skeleton.bones())
        if bone_lengths_mm is None:
            bone_lengths_mm = model.reference_bone_lengths_mm(hip_height_mm)
        lengths = torch.as_tensor(np.asarray(bone_lengths_mm, dtype=np.float64))
        if lengths.shape != (n_bones,):
            raise ValueError(f"bone_lengths_mm must have {n_bones} values (the bones of "
                             f"{model.skeleton.name}), got shape {tuple(lengths.shape)}.")
    dtype = model.network.encoder.weight.dtype      # float32, or float64 for exact checks
    with torch.no_grad():
        code = model.network.encode(x_in.to(dtype))[0]
    return _Latent(code, t_in[0].to(dtype), torch.from_numpy(weight).to(dtype),
                   to_mm2 / max(float(weight.sum()), 1.0), frame, lengths)


DECODE_FFT_FRAMES = 128
"""Longest FFT [hidden-unit frames] of :class:`BlockDecoder`'s blocks; each block yields its
FFT length minus the kernel's 12 frames of overlap."""


class BlockDecoder:
    """The decoder's stride-2 transposed convolution (:meth:`~.autoencoder.ConvAutoencoder.
    unpooled_kernel`, padding ``padding``) done by FFT in overlapping blocks, for the latent
    optimisation's Adam loop, where the decode and its gradient take nearly all of the time.

    Time-major: hidden units (S, H) in, motion (2S, C) out, output frame 2s + p (phase
    p = 0, 1) a correlation of the units with the kernel taps of that phase: 13 taps per phase
    and 256 × 51 channels for the paper's network. In the frequency domain each block costs one
    256 × 102 complex product per frequency instead of 13 real ones per frame (overlap-save:
    zero padding at both ends, so no wrap-around). The FFTs run along the time axis of the
    time-major arrays (scipy's, which read and write that axis in place, where PyTorch's
    transpose it), so the frequency-major spectra feed the products without a transposed copy
    of the 256 hidden channels. The gradient against the units is the convolution with the
    same taps by the same blocks (:meth:`adjoint`). The blocks are sized for ``n_units``
    hidden-unit frames: as few as FFTs of at most :data:`DECODE_FFT_FRAMES` allow, each the
    shortest fast FFT length that holds its share, so a short take is not padded to a full
    block (the products' cost is proportional to the frequencies); None: full blocks. Any
    length decodes correctly. The result equals ``conv_transpose1d(units.T[None], kernel,
    stride=2, padding=padding)`` to float32 rounding (tests/methods/test_latent.py compares
    values and gradient, 1e-5 of their scale). Its cost against the direct form:
    ``adam_step_decode_and_gradient`` in bench/results/latent.json."""

    def __init__(self, kernel: torch.Tensor, padding: int, n_units: int | None = None):
        n_hidden, n_channels, taps = kernel.shape
        offsets = _phase_offsets(padding, taps)
        self.first, last = min(offsets.values()), max(offsets.values())
        self.taps = last - self.first + 1
        self.reach = stream_gap(padding, taps)   # units between two takes of one stream
        self.n_fft = DECODE_FFT_FRAMES
        if n_units is not None:
            n_units = max(int(n_units), 1)
            n_blocks = -(-n_units // (DECODE_FFT_FRAMES - self.taps + 1))
            self.n_fft = next_fast_len(-(-n_units // n_blocks) + self.taps - 1, real=True)
        self.block = self.n_fft - self.taps + 1
        phased = torch.zeros(2, n_channels, n_hidden, self.taps, dtype=kernel.dtype)
        for (p, m), o in offsets.items():
            phased[p, :, :, o - self.first] = kernel[:, :, m].T
        # correlation = product with the conjugate spectrum; (F, hidden, 2 · channels), the
        # output channels phase-major (p · C + c)
        self.spectrum = torch.fft.rfft(phased.reshape(2 * n_channels, n_hidden, self.taps),
                                       n=self.n_fft).conj().permute(2, 1, 0).contiguous()
        # its conjugate transpose (F, 2 · channels, hidden), the adjoint's convolution
        self.spectrum_h = self.spectrum.mH.resolve_conj().contiguous()
        self.n_channels = n_channels

    def __call__(self, units: torch.Tensor) -> torch.Tensor:
        """(2S, C) of hidden units (S, H), with its gradient against the units."""
        return _Decode.apply(units, self)

    def decode(self, units: torch.Tensor) -> torch.Tensor:
        """:meth:`__call__` without its gradient."""
        s = units.shape[0]
        y = self._blocks(units, self.spectrum, -self.first, slice(0, self.block), s)
        return y.reshape(2 * s, self.n_channels)       # (S, 2, C): frame 2s + p, channel c

    def adjoint(self, grad: torch.Tensor) -> torch.Tensor:
        """(S, H) gradient against the hidden units of the (2S, C) gradient against the
        output: the convolution with the taps that the decode correlates with, by the same
        blocks (overlap-save keeping each block's last ``block`` frames)."""
        s = grad.shape[0] // 2
        return self._blocks(grad.reshape(s, 2 * self.n_channels), self.spectrum_h,
                            self.taps - 1 + self.first, slice(self.taps - 1, None), s)

    def _blocks(self, x, spectrum, head: int, keep: slice, n_out: int) -> torch.Tensor:
        """(n_out, C_out): x (L, C_in) padded with ``head`` zero frames in front, cut into
        blocks of ``n_fft`` frames every ``block``, each multiplied in the frequency domain by
        ``spectrum`` (F, C_in, C_out); ``keep`` of each block's inverse FFT is its output."""
        n, c = x.shape
        n_blocks = -(-n_out // self.block)
        padded = torch.nn.functional.pad(x, (0, 0, head, n_blocks * self.block + self.taps
                                             - 1 - head - n))
        blocks = torch.as_strided(padded, (self.n_fft, n_blocks, c), (c, self.block * c, 1))
        spec = torch.from_numpy(scipy.fft.rfft(blocks.numpy(), axis=0))  # (F, blocks, C_in)
        out = torch.matmul(spec, spectrum).numpy()                      # (F, blocks, C_out)
        y = scipy.fft.irfft(out, n=self.n_fft, axis=0)[keep]            # (block, blocks, C_out)
        y = torch.from_numpy(y).transpose(0, 1).reshape(n_blocks * self.block, -1)
        return y[:n_out]


def _phase_offsets(padding: int, kernel_taps: int) -> dict:
    """{(phase p, kernel tap m): offset o}: output frame 2s + p of the stride-2 transposed
    convolution (padding ``padding``) reads hidden unit s + o through tap m."""
    return {(p, m): (p + padding - m) // 2 for p in (0, 1) for m in range(kernel_taps)
            if (p + padding - m) % 2 == 0}


def stream_gap(padding: int, kernel_taps: int) -> int:
    """Hidden-unit frames between two takes laid end to end in one stream of units such that
    no output frame of either reads a unit of the other (:attr:`BlockDecoder.reach`): the
    farthest offset an output reads, on either side."""
    offsets = _phase_offsets(padding, kernel_taps).values()
    return max(max(offsets), -min(offsets), 0)


class _Decode(torch.autograd.Function):
    """:class:`BlockDecoder`'s decode, with the gradient against the units from its
    :meth:`~BlockDecoder.adjoint`: one FFT product per block, where PyTorch's gradient of the
    forward's FFTs and blocks (a full complex FFT, and the blocks' overlap added into a new
    zero array) cost twice the product itself. No gradient reaches the kernel."""

    @staticmethod
    def forward(ctx, units, decoder):
        ctx.decoder = decoder
        return decoder.decode(units)

    @staticmethod
    def backward(ctx, grad):
        return ctx.decoder.adjoint(grad.contiguous()), None


def _optimise(problems: list[_Latent], model: MotionModel, iterations: int, lr: float,
              bone_weight: float, project: bool) -> list[torch.Tensor]:
    """The decoded (1, C, T') outputs of the problems, optimised together (:func:`assisted_many`).

    The problems lie end to end in one time-major stream of hidden units, each followed by
    :attr:`BlockDecoder.reach` units held at the value that decodes to nothing, so the decode
    of the stream is the decode of each problem, and the FFT blocks are full whatever the takes'
    lengths (a batch padded to its longest take spent a fifth of its products on padding)."""
    net = model.network
    dtype = problems[0].target.dtype
    starts = [0]
    with torch.no_grad():
        kernel = net.unpooled_kernel()
        gap = stream_gap(net.width // 2, kernel.shape[2])
        for p in problems:
            starts.append(starts[-1] + p.code.shape[1] + gap)
        units = starts.pop()
        fast = BlockDecoder(kernel, net.width // 2, units)
        bias = net.encoder.bias.detach()[None, :]
    h = torch.zeros(units, net.n_hidden, dtype=dtype)
    live = torch.zeros(units, 1, dtype=dtype)           # 1 on the problems' own hidden units
    target = torch.zeros(2 * units, net.n_channels, dtype=dtype)
    weight = torch.zeros(2 * units, net.n_channels, dtype=dtype)   # × each one's 1 / count
    for p, s in zip(problems, starts):
        n = p.code.shape[1]
        h[s:s + n] = p.code.T
        live[s:s + n] = 1.0
        target[2 * s:2 * (s + n)] = p.target.T
        weight[2 * s:2 * (s + n)] = p.weight.T * p.to_mean_mm2

    bone_term = bone_weight > 0
    if bone_term:
        # bone vectors straight from the channels (joint-major, phantom first): a dense
        # (C × 3·bones) difference matrix, whose gradient is one matmul (indexing's is slow)
        bones_of = model.skeleton.bones()
        diff = torch.zeros(net.n_channels, 3 * len(bones_of), dtype=dtype)
        for b, (c, pa) in enumerate(bones_of):
            for axis in range(3):
                diff[3 * (c + 1) + axis, 3 * b + axis] = 1.0
                diff[3 * (pa + 1) + axis, 3 * b + axis] = -1.0
        diff_mean = torch.from_numpy(model.mean).to(dtype)[None, :] @ diff      # (1, 3B) mm
        # per output frame: its problem's bone lengths, frame scale and weight in the mean
        # over (T, bones); 0 outside the problems' own frames
        lengths = torch.zeros(2 * units, len(bones_of), dtype=dtype)
        scale = torch.ones(2 * units, 1, dtype=dtype)
        per_mean = torch.zeros(2 * units, 1, dtype=dtype)
        for p, s in zip(problems, starts):
            t = p.frame.n_frames
            lengths[2 * s:2 * s + t] = p.bone_lengths_mm.to(dtype)[None, :]
            scale[2 * s:2 * s + t] = p.frame.scale
            per_mean[2 * s:2 * s + t] = 1.0 / (t * len(bones_of))
    h.requires_grad_(True)
    opt = torch.optim.Adam([h], lr=lr)
    for _ in range(iterations):
        opt.zero_grad()
        y = fast((h - bias) * live)                                    # (2S, C)
        loss = (((y - target) ** 2) * weight).sum()
        if bone_term:
            vec = (model.std_mm * (y @ diff) + diff_mean) / scale              # (2S, 3B) mm
            sq = vec * vec                 # columns 3b + axis; norm() over them is 5x slower
            # (a floor of 1e-6 mm keeps the gradient of a zero-length bone finite)
            length = (sq[:, 0::3] + sq[:, 1::3] + sq[:, 2::3]).clamp_min(1e-12).sqrt()
            loss = loss + bone_weight * (((length - lengths) ** 2) * per_mean).sum()
        loss.backward()
        opt.step()
        if project:
            with torch.no_grad():
                h.clamp_(min=0.0)
    with torch.no_grad():   # the result as the network decodes
        y = torch.nn.functional.conv_transpose1d(((h - bias) * live).T[None], kernel,
                                                 stride=2, padding=net.width // 2)
    return [y[:, :, 2 * s:2 * s + p.target.shape[1]] for p, s in zip(problems, starts)]


def refined(x, mask, model: MotionModel, *, tkf_params: dict,
            hip_height_mm: float | None = None, keep_observed: bool = False,
            reconstruction=None) -> np.ndarray:
    """TKF-R: the autoencoder's reconstruction of x (gaps filled; the hip height, unless given,
    from :func:`robust_hip_height_mm` with the same ``q`` and ``r``), then :func:`~.kalman.tkf`
    on it with ``tkf_params`` (``fps`` required; e.g. ``q``, ``r``, ``adaptive``, ``rts``).
    ``keep_observed``: give the TKF the measured samples themselves and the reconstruction only
    in the gaps (default False: the reconstruction everywhere, as the paper describes TKF-R).
    ``reconstruction``: that reconstruction (T, J, 3) mm if already made (``ae_only`` of x
    with the same hip height), e.g. by the ``ae`` method of the same sequence.
    Returns (T, J, 3) float64 mm."""
    if "fps" not in tkf_params:
        raise ValueError("refined: tkf_params needs 'fps' (the frame rate in Hz).")
    y = ae_only(x, mask, model, hip_height_mm=hip_height_mm, hip_filter=tkf_params) \
        if reconstruction is None else reconstruction
    return tkf(_refined_input(x, mask, y, keep_observed), **tkf_params)


def refined_many(xs, masks, reconstructions, tkf_params: list[dict], *,
                 keep_observed: bool = False) -> list:
    """:func:`refined` of many sequences whose reconstructions are made (``ae_only`` of each x,
    (T, J, 3) mm), the TKFs of those with equal ``tkf_params`` in one call
    (:func:`~.kalman.filter_many`, the same values to rounding). Returns a list of (T, J, 3)
    float64 mm."""
    ys = [_refined_input(x, mask, y, keep_observed)
          for x, mask, y in zip(xs, masks, reconstructions)]
    return filter_many(ys, [None] * len(ys), tkf_params, tobit=True)


def _refined_input(x, mask, reconstruction, keep_observed: bool) -> np.ndarray:
    """What TKF-R filters: the reconstruction, or with ``keep_observed`` the measured samples
    of x and the reconstruction only in its gaps."""
    y = np.asarray(reconstruction, dtype=np.float64)
    if keep_observed:
        y = np.where(valid_samples(x, mask)[..., None], x, y)
    return y


def kf_a(x, mask, model: MotionModel, *, fps: float, q: float = DEFAULT_Q_MM2_S3,
         r: float = DEFAULT_R_MM2, rts: bool = False,
         max_gap_s: float | None = DEFAULT_MAX_GAP_S, **assist) -> np.ndarray:
    """KF-A: :func:`assisted` toward the constant-velocity KF of x (``fps`` Hz, ``q`` mm²/s³,
    ``r`` mm²; see :func:`~.kalman.kf`). ``assist``: keywords of :func:`assisted`. Over runs of
    missing input longer than ``max_gap_s`` [s] the target and the output are NaN
    (:func:`~.kalman.limit_gaps`)."""
    return filter_assisted_many([x], [mask], model, [{"fps": fps, "q": q, "r": r, "rts": rts,
                                                      "max_gap_s": max_gap_s}],
                                tobit=False, **_one(assist))[0]


def tkf_a(x, mask, model: MotionModel, *, fps: float, q: float = DEFAULT_Q_MM2_S3,
          r: float = DEFAULT_R_MM2, adaptive: AdaptiveLimits | bool = True, rts: bool = False,
          max_gap_s: float | None = DEFAULT_MAX_GAP_S, **assist) -> np.ndarray:
    """TKF-A: :func:`assisted` toward the Tobit KF of x (adaptive limits by default; see
    :func:`~.kalman.tkf`). ``assist``: keywords of :func:`assisted`. Over runs of missing
    input longer than ``max_gap_s`` [s] the target and the output are NaN."""
    return filter_assisted_many([x], [mask], model, [{"fps": fps, "q": q, "r": r,
                                                      "adaptive": adaptive, "rts": rts,
                                                      "max_gap_s": max_gap_s}],
                                tobit=True, **_one(assist))[0]


def filter_assisted_many(xs, masks, model: MotionModel, filters: list[dict], *, tobit: bool,
                         **assist) -> list:
    """:func:`kf_a` (``tobit`` False) or :func:`tkf_a` (True) of many sequences, the latent
    optimisation batched (:func:`assisted_many`; its keywords in ``assist``). ``filters``: per
    sequence the filter's keywords (``fps`` required; ``q``, ``r``, ``rts``, ``max_gap_s``,
    and ``adaptive`` for the TKF). Returns a list of (T, J, 3) float64 mm."""
    outs = assisted_many(xs, masks, model, filter_many(xs, masks, filters, tobit=tobit),
                         **assist)
    return [limit_gaps(out, valid_samples(x, mask), f["fps"],
                       f.get("max_gap_s", DEFAULT_MAX_GAP_S))
            for out, x, mask, f in zip(outs, xs, masks, filters)]


def _one(assist: dict) -> dict:
    """:func:`assisted`'s keywords for one sequence → :func:`assisted_many`'s."""
    assist = dict(assist)
    for one, many in (("hip_height_mm", "hip_heights_mm"), ("bone_lengths_mm", "bone_lengths_mm")):
        if one in assist:
            assist[many] = [assist.pop(one)]
    return assist


def tkf_r(x, mask, model: MotionModel, *, fps: float, q: float = DEFAULT_Q_MM2_S3,
          r: float = DEFAULT_R_MM2, adaptive: AdaptiveLimits | bool = True, rts: bool = False,
          hip_height_mm: float | None = None, keep_observed: bool = False,
          max_gap_s: float | None = DEFAULT_MAX_GAP_S, reconstruction=None) -> np.ndarray:
    """TKF-R: :func:`refined` with the Tobit KF's parameters; NaN over runs of missing input
    longer than ``max_gap_s`` [s] (the autoencoder fills every gap, but a long one is invented)."""
    out = refined(x, mask, model, hip_height_mm=hip_height_mm, keep_observed=keep_observed,
                  tkf_params={"fps": fps, "q": q, "r": r, "adaptive": adaptive, "rts": rts},
                  reconstruction=reconstruction)
    return limit_gaps(out, valid_samples(x, mask), fps, max_gap_s)


def on_data_joints(method, x, mask, model: MotionModel, joint_names, *targets, **params):
    """``method(x, mask, model, *targets, **params)`` on data whose joints are either the
    model's skeleton or its phantom layout (phantom first, e.g. CMU21P shards of the CMU
    pipelines). The phantom is left out of the method, and the output's phantom is what the
    phantom is by definition: the output's root projected to the floor, at the height of the
    input's phantom (its median y). Returns (T, J, 3) float64 mm for the data's J."""
    first, x_in, mask_in, restore = model_joints(x, mask, model, joint_names)
    return restore(method(x_in, mask_in, model, *(t[:, first:] for t in targets), **params))


def model_joints(x, mask, model: MotionModel, joint_names):
    """The data's joints as the model's (:func:`on_data_joints`): ``(first, x, mask, restore)``,
    where ``first`` is the index of the first model joint in the data (1 with a phantom),
    ``x`` and ``mask`` are the model's joints, and ``restore(out)`` puts a method's (T, J, 3)
    output back into the data's joints. ValueError for joints of neither layout."""
    names = tuple(joint_names)
    if names == model.skeleton.joint_names:
        return 0, x, mask, lambda out: out
    if names != model.layout.joint_names:
        raise ValueError(f"the data's {len(names)} joints are neither {model.skeleton.name}'s "
                         f"nor its phantom layout's; this autoencoder cannot run on them.")
    x = np.asarray(x, dtype=np.float64)
    valid = valid_samples(x, mask)
    floor_y = x[:, 0, 1][valid[:, 0]]
    floor_height_mm = np.median(floor_y) if floor_y.size else 0.0

    def restore(inner):
        phantom = inner[:, :1].copy()
        phantom[..., 1] = floor_height_mm
        return np.concatenate([phantom, inner], axis=1)

    return 1, x[:, 1:], valid[:, 1:], restore


def _mask_or_none(x, mask):
    return None if mask is None else valid_samples(x, mask)


