"""Kalman baselines of the paper: a constant-velocity KF and the Tobit KF (docs/formats.md §5).

Every channel (joint × axis, and sequence, if you stack them) is an independent 1-D problem with
the same model, so the filters keep one state per channel in flat arrays and loop over time only.

Symbols (per channel; units for positions in mm):

- ``Δt``  frame interval, 1/fps [s]
- ``x = (p, v)``  state: position p [mm] and velocity v [mm/s]
- ``A = [[1, Δt], [0, 1]]``  constant-velocity transition
- ``H = [1, 0]``  the measurement is the position
- ``q``  power spectral density of the white acceleration [mm²/s³]
- ``Q = q·[[Δt³/3, Δt²/2], [Δt²/2, Δt]]``  process noise of continuous white-noise acceleration
  (Bar-Shalom's CWNA model; filterpy's ``Q_continuous_white_noise(2, Δt, q)``)
- ``r = R = σ²``  measurement noise variance [mm²]; σ = √r [mm]
- ``P``  state covariance [[mm², mm²/s], [mm²/s, mm²/s²]]
- ``x⁻, P⁻``  prediction: x⁻ = A·x, P⁻ = A·P·Aᵀ + Q
- ``z = H·x⁻``  predicted measurement [mm]
- ``y``  measurement [mm]; NaN, ±inf or ``mask`` False = missing: predict only
- ``T_L, T_U``  censoring limits [mm] (Tobit KF only)
- ``a = (T_L − z)/σ, b = (T_U − z)/σ``  limits in units of σ
- ``Φ, φ``  standard normal cdf (``scipy.special.ndtr``) and pdf
- ``p_un = Φ(b) − Φ(a)``  probability that y is not censored
- ``λ = (φ(a) − φ(b))/p_un``  inverse Mills ratio of the truncated normal
- ``E[y] = p_un·(z + σλ) + Φ(a)·T_L + (1 − Φ(b))·T_U``  expected censored measurement
- ``R̃ = σ²·[1 + (a·φ(a) − b·φ(b))/p_un − λ²]``  variance of the truncated normal
- ``K = P⁻Hᵀ·p_un·(p_un²·H·P⁻·Hᵀ + R̃)⁻¹``  Tobit gain (p_un = 1, R̃ = σ² gives the KF gain)
- ``x⁺ = x⁻ + K·(y − E[y])``, ``P⁺ = (I − K·p_un·H)·P⁻``  update

Initialisation: at each channel's first valid sample, x⁺ = (y, 0) and P⁺ = diag(r, v0_std²); the
output is NaN before it. At a missing sample the output is the prediction (the smoothed estimate
with ``rts=True``), so the filters fill short gaps (that is what the drop-out experiments of the
paper measure), but not long ones: over a run of missing input longer than ``max_gap_s``
(default :data:`DEFAULT_MAX_GAP_S`, 0.5 s), the output is NaN (:func:`limit_gaps`), because a
constant-velocity bridge of a limb over a longer time is invented, not measured. Pass the input's
mask on if you need to know which frames were measured.

Defaults (30 Hz mocap in mm): ``q = 5e6`` mm²/s³ and ``r = 1600`` mm² (σ = 40 mm), and for the
adaptive limits ``c = 0.05``, ``window_frames = 60``, half-width at least 3σ. They were chosen on
the authors' published front-facing D-Mocap of subjects S01 and S02 (the dataForAutoencoder
pairs), on the mean Euclidean joint error over all frames and joints (the grid: docs/releases.md;
the current figures: docs/results.md). On that data the TKF gets better as c shrinks, because
D-Mocap's gross outliers are themselves the largest steps |Δy| in the window and so widen the
limits exactly when they should hold; with small c the half-width is the 3σ floor most of the
time. Tune q and r to your noise: they are starting points.
Because they were chosen on S01 and S02, an evaluation of those subjects with them is not
held-out for these parameters: ``mhad_ext evaluate --cross-subject --tune-filters`` chooses q, r
and c per fold on the training subject only. With c = 0.05 the TKF is in practice a fixed ±3σ
gate, not velocity-adaptive; the paper's rule as written (c = 1, the window centred at the
previous step, ``min_half_width_mm = 0`` and ``contain_prediction = False``: neither of our
guards) is the ``tkf-paper`` method.

A property of the TKF itself, reproduced here: its gain uses the *predicted* probability p_un,
not whether this particular y was censored. Once the prediction z is several σ beyond a fixed
limit (a motion that turns back while censored, or a poor start), p_un ≈ 0, uncensored
measurements are ignored too and the filter coasts at constant velocity for good. For example a
200 mm, 0.25 Hz sine with σ = 30 mm censored at 195 mm runs away after its first peak. It does
well where the true state stays near or inside the limits (a joint held against a range limit,
most of its samples censored, where it beats the KF: tests/methods/test_kalman.py). Adaptive
limits, centred on the last estimate, get there when the predicted step Δt·v exceeds the
half-width by several σ: with sparse measurements and a small σ (CMU with half of the
samples dropped, r = 100 mm²) the filter ran away to metres. So by default (``AdaptiveLimits.contain_prediction``)
the adaptive limits are widened, at the steps where the prediction falls outside them, to
contain it with its innovation's 3σ gate z ± 3·√(H·P⁻·Hᵀ + r). That bounds the error; it does
not make a narrow half-width track fast motion, because the clipping still bounds each
correction (raise ``c`` for clean, fast data: tests/methods/test_kalman.py).

Speed against filterpy's ``KalmanFilter``: bench/README.md (bench/bench_kalman.py).

Sequences of different lengths are batched by :func:`filter_sequences` (NaN padding within
length buckets). Outputs are float64.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d
from scipy.special import ndtr

DEFAULT_Q_MM2_S3 = 5e6
"""Default white-acceleration spectral density [mm²/s³] (see the module docstring)."""

DEFAULT_R_MM2 = 1600.0
"""Default measurement noise variance [mm²], σ = 40 mm."""

DEFAULT_V0_STD_MM_S = 1000.0
"""Default standard deviation of the initial velocity [mm/s]: the speed of a brisk limb motion."""

DEFAULT_MAX_GAP_S = 0.5
"""Longest run of missing input [s] that a filter's or smoother's output bridges (see
:func:`limit_gaps`); over a longer run the output is missing.

Why 0.5 s: a constant-velocity bridge is about as good as the data around it for a fraction of
a limb movement, then it drifts away. Gaps cut into the published front D-Mocap of S01 and S02
(experiments/gap_bridge_error.py: one random joint, 4 places in each of 67 sequences, ``kf(rts=True)``
with the defaults) are bridged with a mean error over the gap's frames of 99 mm at 0.2 s, 127 mm
at 0.3 s, 160 mm at 0.5 s, 267 mm at 1 s and 434 mm at 2 s, against the D-Mocap's own 96 mm. Up
to 0.5 s the bridge costs at most about 1.7× the sensor's error, which is still a plausible
pose; past a second it is a guess. Half a second is also half a period of a 1 Hz movement
(waving, walking), after which a limb has turned back. The paper's drop-out conditions drop
samples independently (at 50 %, a run of more than 15 frames at 30 Hz is a rare event), so
this limit leaves them almost untouched; pass ``max_gap_s=None`` to bridge every gap."""

LIMIT_MAX_MM = 1e50
"""Limits beyond ±1e50 mm, including ±inf, are clamped to it. Then a and b are finite (so
a·Φ(a) and b·φ(b) are −huge·0 = 0, not NaN), while Φ, φ and those products are exactly 0 or 1
in float64, so the Tobit KF with infinite limits is bit for bit the KF. (a² stays finite
for any σ above 1e-100 mm.)"""

P_UN_MIN = 1e-12
"""Guard for p_un → 0 (the measurement is almost surely censored). The exact gain K → 0 in
that limit, and the formulas for λ and R̃ divide by p_un, so below this value the update is
skipped (K = 0: predict only) and p_un is replaced by P_UN_MIN in the divisions, which keeps
every number finite. R̃ is also clamped at 0 from below against rounding (a variance cannot be
negative), so the gain's denominator stays positive."""

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


@dataclass(frozen=True)
class AdaptiveLimits:
    """Adaptive censoring limits of Loumponias et al. for :func:`tkf`.

    At step k the limits are ``T_L,U = x̂_{k−1} ∓ h_k`` with the half-width
    ``h_k = max(c · max|Δy|, min_half_width_mm)``, the maximum taken over the consecutive
    differences of the measurements in a window of ``window_frames`` frames: by default the
    frames before k (k−W … k−1; causal; shorter at the start of a sequence), with
    ``centred=True`` the frames around k−1 (k−1−W/2 … k−1+W/2, the paper's "centred at the
    previous time step"; it reads up to W/2 − 1 frames ahead of k, so the filter is no longer
    causal). Differences across missing samples are not counted.
    A measurement that jumps further than ``h_k`` from the last estimate is clipped to the limit
    and treated as censored there, which bounds the pull of outliers.

    Parameters
    ----------
    c : float
        Multiplier of the largest recent step (not published; default 0.05, chosen on the
        published D-Mocap of S01 and S02: see the module docstring).
    window_frames : int
        Past window in frames (default 60: 2 s at 30 Hz; the paper's range is 50–80).
    min_half_width_mm : float or None
        Lower bound of h_k in mm, so a still joint or the first frames never make the limits
        collapse onto the estimate. None (default) means 3σ = 3·√r.
    centred : bool
        The window centred at the previous step (the paper's wording) instead of the causal
        window ending there (default False: causal, so the TKF stays a filter that can run
        online; both are measured in docs/results.md, "Baseline fidelity").
    contain_prediction : bool
        Where the prediction z falls outside the limits, widen them to contain
        z ± 3·√(H·P⁻·Hᵀ + r), at least ``min_half_width_mm`` (default True). Without it, a predicted step Δt·v larger than
        the half-width puts z outside the limits, p_un → 0, the gain → 0, and the filter coasts
        away from its measurements for good (see the module docstring). With sparse
        measurements and a small σ that happens within a few frames: on CMU with 50 % drop-out
        (30 Hz, r = 100 mm², q = 3e6) the per-coordinate RMSE was 18 m without the guard and
        91 mm with it, while on the published D-Mocap of S01–S02 the guard changes the mean
        error by 0.2 mm (74.54 → 74.75 mm). False gives the limits of Loumponias et al.
    """

    c: float = 0.05
    window_frames: int = 60
    min_half_width_mm: float | None = None
    contain_prediction: bool = True
    centred: bool = False

    def __post_init__(self):
        if not (np.isfinite(self.c) and self.c > 0):
            raise ValueError(f"AdaptiveLimits: c must be a positive number, got {self.c!r}.")
        if int(self.window_frames) != self.window_frames or self.window_frames < 2:
            raise ValueError("AdaptiveLimits: window_frames must be an integer ≥ 2 (frames), "
                             f"got {self.window_frames!r}; the paper uses 50–80.")
        if self.min_half_width_mm is not None and not self.min_half_width_mm >= 0:
            raise ValueError("AdaptiveLimits: min_half_width_mm must be ≥ 0 (mm) or None, "
                             f"got {self.min_half_width_mm!r}.")


def white_acceleration_q(fps: float, q: float) -> np.ndarray:
    """Process noise Q (2, 2) of continuous white acceleration with density ``q`` [mm²/s³]."""
    dt = 1.0 / fps
    return q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])


def constant_velocity_model(fps: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition A and process noise Q of the constant-velocity model at ``fps`` [Hz]."""
    return np.array([[1.0, 1.0 / fps], [0.0, 1.0]]), white_acceleration_q(fps, q)



def kf(z, *, fps: float, q: float = DEFAULT_Q_MM2_S3, r: float = DEFAULT_R_MM2, mask=None,
       rts: bool = False, v0_std_mm_s: float = DEFAULT_V0_STD_MM_S,
       max_gap_s: float | None = DEFAULT_MAX_GAP_S) -> np.ndarray:
    """Constant-velocity Kalman filter (or RTS smoother) of every channel of ``z``.

    Parameters
    ----------
    z : array (T, ...)
        Measurements in mm, time on axis 0, any trailing shape: (T, J, 3) positions, or
        (T, N, J, 3) sequences of equal length. NaN or ±inf = missing.
    fps : float
        Frame rate [Hz]; Δt = 1/fps.
    q : float
        White-acceleration spectral density [mm²/s³] (default 5e6).
    r : float
        Measurement noise variance [mm²] (default 1600, σ = 40 mm).
    mask : bool array, optional
        False = missing. Its shape is ``z.shape`` or a leading part of it, e.g. (T, J) for
        (T, J, 3) positions.
    rts : bool
        Return the Rauch–Tung–Striebel smoothed positions instead of the filtered ones.
    v0_std_mm_s : float
        Standard deviation of the initial velocity [mm/s] (default 1000).
    max_gap_s : float or None
        Longest run of missing samples [s] the output bridges (default 0.5 s,
        :data:`DEFAULT_MAX_GAP_S`); over a longer run, including one at either end, the output
        is NaN (:func:`limit_gaps`). None or inf: bridge every gap.

    Returns
    -------
    array of ``z.shape``, float64, mm: the filtered (or smoothed) positions; NaN before each
    channel's first valid sample, wherever a channel has none, and over runs of missing samples
    longer than ``max_gap_s``.
    """
    _check_max_gap(max_gap_s)
    m = _Measurements(z, mask, fps, q, r, v0_std_mm_s)
    c = m.constants
    p, v, ppp, ppv, pvv = m.initial_state()
    out, history = m.outputs(rts)
    for k in range(m.n_frames):
        if k:
            p, v, ppp, ppv, pvv = _predict(p, v, ppp, ppv, pvv, c)
        gain = m.w[k] / (ppp + c.r)            # (H·P⁻·Hᵀ + R)⁻¹, times 0 where y is missing
        k_p, k_v = ppp * gain, ppv * gain      # K = P⁻·Hᵀ·(H·P⁻·Hᵀ + R)⁻¹
        innovation = m.y[k] - p                # y − H·x⁻
        p = p + k_p * innovation               # x⁺ = x⁻ + K·(y − H·x⁻)
        v = v + k_v * innovation
        pvv = pvv - k_v * ppv                  # P⁺ = (I − K·H)·P⁻
        one_minus = c.one - k_p
        ppp, ppv = ppp * one_minus, ppv * one_minus
        m.record(k, out, history, p, v, ppp, ppv, pvv)
    return m.finish(out, history, max_gap_s)


def tkf(z, *, fps: float, q: float = DEFAULT_Q_MM2_S3, r: float = DEFAULT_R_MM2, lower=None,
        upper=None, adaptive: AdaptiveLimits | bool | None = None, clip: bool = True, mask=None,
        rts: bool = False, v0_std_mm_s: float = DEFAULT_V0_STD_MM_S,
        max_gap_s: float | None = DEFAULT_MAX_GAP_S) -> np.ndarray:
    """Tobit Kalman filter (Allik et al. 2016) of every channel of ``z``.

    Parameters are those of :func:`kf`, plus:

    lower, upper : float or array, optional
        Fixed censoring limits T_L, T_U in mm, broadcastable to ``z.shape`` (a scalar, one per
        channel, or one per frame and channel). None = −∞ / +∞; infinite or huge limits are
        clamped to ±``LIMIT_MAX_MM``. With both infinite the filter is exactly :func:`kf`.
    adaptive : AdaptiveLimits, True or None
        Adaptive limits around the last estimate (Loumponias et al.) instead of fixed ones;
        True means ``AdaptiveLimits()``. Cannot be combined with ``lower``/``upper``.
    clip : bool
        Clip each measurement to [T_L, T_U] before the update (default True): a sensor that
        censors reports the limit, and with adaptive limits this is what bounds outliers.

    Returns
    -------
    array of ``z.shape``, float64, mm (see :func:`kf`).
    """
    if adaptive is True:
        adaptive = AdaptiveLimits()
    if adaptive is False:
        adaptive = None
    if adaptive is not None:
        if not isinstance(adaptive, AdaptiveLimits):
            raise TypeError("tkf: adaptive must be an AdaptiveLimits, True or None, got "
                            f"{type(adaptive).__name__}.")
        if lower is not None or upper is not None:
            raise ValueError("tkf: give either fixed limits (lower/upper) or adaptive limits, "
                             "not both.")
    _check_max_gap(max_gap_s)
    m = _Measurements(z, mask, fps, q, r, v0_std_mm_s)
    c = m.constants
    if adaptive is not None:
        floor_mm = 3.0 * np.sqrt(r) if adaptive.min_half_width_mm is None \
            else adaptive.min_half_width_mm
        h = adaptive_half_width_mm(m.y, m.valid, adaptive.c, int(adaptive.window_frames), floor_mm,
                                   centred=adaptive.centred)
        offsets = np.stack([-h, h], axis=1)    # (T, 2, C): T_L,U = x̂_{k−1} ∓ h_k
    else:
        limits = _fixed_limits(lower, upper, m.shape)  # (2, C) = (T_L, T_U), or (T, 2, C)
        if clip:                               # fixed limits: clip every frame at once
            m.y = np.minimum(np.maximum(m.y, limits[..., 0, :]), limits[..., 1, :])
        varying = limits.ndim == 3
    p, v, ppp, ppv, pvv = m.initial_state()
    out, history = m.outputs(rts)
    for k in range(m.n_frames):
        if adaptive is not None:
            limits_k = p + offsets[k]          # around x̂_{k−1}, before the prediction
        else:
            limits_k = limits[k] if varying else limits
        if k:
            p, v, ppp, ppv, pvv = _predict(p, v, ppp, ppv, pvv, c)
        if adaptive is not None and adaptive.contain_prediction:
            d = p - limits_k
            outside = d[0] * d[1] > 0.0        # z below T_L or above T_U (cheap test first)
            if outside.any():
                gate = np.maximum(floor_mm, 3.0 * np.sqrt(ppp + c.r))   # 3σ of the innovation
                limits_k = np.where(outside, np.stack([np.minimum(limits_k[0], p - gate),
                                                       np.maximum(limits_k[1], p + gate)]),
                                    limits_k)
        y = m.y[k]
        if clip and adaptive is not None:
            y = np.minimum(np.maximum(y, limits_k[0]), limits_k[1])
        p_un, p_safe, ey_minus_z, r_tilde = _censored_moments(limits_k, p, c)  # z = H·x⁻ = p
        # K = P⁻·Hᵀ·p_un·(p_un²·H·P⁻·Hᵀ + R̃)⁻¹, zero where y is missing or p_un < P_UN_MIN
        informative = m.w[k] * (p_un >= c.p_un_min)
        gain = informative * p_safe / (p_safe * p_safe * ppp + r_tilde)
        k_p, k_v = ppp * gain, ppv * gain
        innovation = y - p - ey_minus_z       # y − E[y]
        p = p + k_p * innovation               # x⁺ = x⁻ + K·(y − E[y])
        v = v + k_v * innovation
        pvv = pvv - (k_v * p_safe) * ppv       # P⁺ = (I − K·p_un·H)·P⁻
        one_minus = c.one - k_p * p_safe
        ppp, ppv = ppp * one_minus, ppv * one_minus
        m.record(k, out, history, p, v, ppp, ppv, pvv)
    return m.finish(out, history, max_gap_s)


def censored_moments(z, sigma, lower, upper):
    """Moments of the censored measurement y = clip(N(z, σ²), T_L, T_U), as the TKF uses them.

    ``z``, ``sigma`` (mm) and the limits ``lower``, ``upper`` (mm, may be ±inf) broadcast
    together. Returns ``(p_un, e_y, r_tilde)``: the probability of no censoring, E[y] [mm] and
    the variance R̃ [mm²] of the truncated normal (the uncensored part), with the guards of
    ``LIMIT_MAX_MM`` and ``P_UN_MIN``.
    """
    z, sigma, lower, upper = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64)
                                                   for a in (z, sigma, lower, upper)))
    c = _Constants(z.shape, sigma=sigma)
    limits = np.clip(np.stack([lower, upper]), -LIMIT_MAX_MM, LIMIT_MAX_MM)
    p_un, _, ey_minus_z, r_tilde = _censored_moments(limits, z, c)
    return p_un, z + ey_minus_z, r_tilde


def adaptive_half_width_mm(y, valid, c: float, window_frames: int,
                           min_half_width_mm: float, centred: bool = False) -> np.ndarray:
    """Half-width h_k [mm] of the adaptive limits at every step k (see :class:`AdaptiveLimits`).

    ``y`` is (T, C) in mm and ``valid`` its (T, C) bool mask. h_0 = ``min_half_width_mm``: there is
    no past at the first frame. ``centred``: the W − 1 differences of the W frames centred at
    k − 1 (for an even W, one frame more before k − 1 than after) instead of those ending at
    k − 1.
    """
    y = np.asarray(y, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    step = np.zeros(y.shape)
    both = valid[1:] & valid[:-1]
    step[1:] = np.where(both, np.abs(np.where(both, y[1:] - y[:-1], 0.0)), 0.0)
    # step[j] = |y_j − y_{j−1}|; h_k needs max(step[k−W+1 .. k−1]), a window of W − 1 values
    # ending at k − 1. maximum_filter1d centres its window; origin shifts it back to causal.
    n = window_frames - 1
    # causal: running[j] = max(step[j−n+1 .. j]); centred: max(step[j−n//2 .. j+n−1−n//2])
    running = maximum_filter1d(step, size=n, axis=0, mode="constant", cval=0.0,
                               origin=0 if centred else (n - 1) // 2)
    max_step = np.zeros(y.shape)
    max_step[1:] = running[:-1]
    return np.maximum(c * max_step, min_half_width_mm)


def long_gaps(valid, fps: float, max_gap_s: float | None) -> np.ndarray:
    """True at every missing sample (``valid`` False) whose run of consecutive missing samples,
    per channel along axis 0, lasts longer than ``max_gap_s`` seconds at ``fps`` Hz (more than
    ``max_gap_s · fps`` frames). Runs at the start and the end of a sequence count as well (the
    output there is an extrapolation). ``valid`` is a (T, ...) bool array; the result has its
    shape. ``max_gap_s`` None or inf: no run is too long."""
    valid = np.asarray(valid, dtype=bool)
    _check_max_gap(max_gap_s)
    if max_gap_s is None or np.isinf(max_gap_s) or valid.size == 0:
        return np.zeros(valid.shape, dtype=bool)
    n = valid.shape[0]
    flat = valid.reshape(n, -1)
    k = np.arange(n)[:, None]
    last = np.maximum.accumulate(np.where(flat, k, -1), axis=0)             # valid at or before k
    following = np.minimum.accumulate(np.where(flat, k, n)[::-1], axis=0)[::-1]   # at or after
    run_frames = following - last - 1                     # length of the missing run holding k
    return (~flat & (run_frames > max_gap_s * fps + 1e-9)).reshape(valid.shape)


def limit_gaps(out_mm, valid, fps: float, max_gap_s: float | None = DEFAULT_MAX_GAP_S):
    """``out_mm`` (T, ...) with NaN wherever the input was missing for longer than ``max_gap_s``
    seconds (:func:`long_gaps` of the input's ``valid`` mask, whose shape is ``out_mm``'s or a
    leading part of it, e.g. (T, J) for (T, J, 3)). Short gaps keep their bridged values.

    Every method that fills gaps (the filters' predictions, the RTS smoothers, the autoencoder
    methods, BRACE) goes through this one function in :mod:`mhad_ext.evaluation`, so the same
    input gaps are missing in every method's output and a coverage figure counts only output
    near real measurements. Returns a float64 copy."""
    out = np.array(out_mm, dtype=np.float64)
    gaps = long_gaps(valid, fps, max_gap_s)
    if gaps.any():
        out[expand_mask(gaps, out.shape, "valid")] = np.nan
    return out


def filter_sequences(sequences: Sequence, *, method: Callable = tkf, masks: Sequence | None = None,
                     max_padding: float = 0.25, **params) -> list[np.ndarray]:
    """Run ``method`` (:func:`kf` or :func:`tkf`) on sequences of different lengths in few calls.

    The sequences (each (T_i, ...) with the same trailing shape, mm) are sorted by length and
    put into buckets whose shortest member is at most ``max_padding`` shorter than the longest;
    each bucket is padded at the end with NaN (missing: predict only, discarded afterwards) and
    filtered in one call with the sequences as extra channels. Padding to the overall longest
    would multiply the work by max/mean length (about 4× for MHAD); concatenating with resets
    would loop over every frame of the set with few channels per step, which is what makes
    Python-level filters slow. Padding only ever follows the real frames, so the result equals
    filtering each sequence alone (also with ``rts=True``, up to rounding).

    ``masks`` is an optional list of per-sequence masks; ``params`` go to ``method`` (``fps`` is
    required). ``max_gap_s`` (in ``params``, default 0.5 s) is applied to each sequence on its
    own (:func:`limit_gaps`), so the padding never lengthens a sequence's final gap. Returns the
    filtered sequences in the input order, float64.
    """
    if not 0 <= max_padding < 1:
        raise ValueError(f"filter_sequences: max_padding must be in [0, 1), got {max_padding!r}.")
    arrays = [np.asarray(s, dtype=np.float64) for s in sequences]
    if not arrays:
        return []
    trailing = arrays[0].shape[1:]
    for i, a in enumerate(arrays):
        if a.ndim < 1 or a.shape[1:] != trailing or a.shape[0] == 0:
            raise ValueError(f"filter_sequences: sequence {i} has shape {a.shape}; every sequence "
                             f"must be (T_i, {', '.join(map(str, trailing))}) with T_i ≥ 1.")
    if masks is not None:
        if len(masks) != len(arrays):
            raise ValueError(f"filter_sequences: {len(masks)} masks for {len(arrays)} sequences.")
        arrays = [np.where(expand_mask(m, a.shape, f"masks[{i}]"), a, np.nan)
                  for i, (a, m) in enumerate(zip(arrays, masks))]
    max_gap_s = params.pop("max_gap_s", DEFAULT_MAX_GAP_S)
    _check_max_gap(max_gap_s)
    order = sorted(range(len(arrays)), key=lambda i: -arrays[i].shape[0])
    out: list[np.ndarray | None] = [None] * len(arrays)
    start = 0
    while start < len(order):
        longest = arrays[order[start]].shape[0]
        stop = start + 1
        while stop < len(order) and arrays[order[stop]].shape[0] >= (1 - max_padding) * longest:
            stop += 1
        members = order[start:stop]
        batch = np.full((longest, len(members)) + trailing, np.nan)
        for j, i in enumerate(members):
            batch[:arrays[i].shape[0], j] = arrays[i]
        result = method(batch, max_gap_s=None, **params)
        for j, i in enumerate(members):
            out[i] = limit_gaps(result[:arrays[i].shape[0], j], np.isfinite(arrays[i]),
                                params["fps"], max_gap_s)
        start = stop
    return out


def filter_many(xs, masks, filters: list[dict], *, tobit: bool) -> list[np.ndarray]:
    """Per sequence x (T, J, 3) mm the constant-velocity KF (``tobit`` False) or the Tobit KF
    (True; adaptive limits unless ``filters`` say otherwise), each with its own ``filters``
    keywords (``fps`` required) and mask (``masks`` entries may be None: NaN = missing).
    Sequences with equal keywords are filtered together by :func:`filter_sequences` (padded at
    the end, the sequences as extra channels): the filters loop over frames in Python, so one
    step on many channels costs about what it costs on one sequence's (issue 26: 4 s of a full
    evaluation's TKF-A for 549 takes one by one). Each channel's arithmetic is the same as in
    one call per sequence, so the values are too, to rounding (tests/methods/test_latent.py:
    within 1e-9 mm). What KF-A's and TKF-A's targets and the kf / tkf methods of an evaluation
    use. Returns a list of (T, J, 3) float64 mm, NaN where the filter gives none (its
    ``max_gap_s`` rule)."""
    groups: list[tuple[dict, list[int]]] = []
    for i, f in enumerate(filters):
        kw = {"max_gap_s": DEFAULT_MAX_GAP_S, **({"adaptive": True} if tobit else {}), **f}
        for group_kw, members in groups:
            if group_kw == kw:
                members.append(i)
                break
        else:
            groups.append((kw, [i]))
    out: list = [None] * len(xs)
    for kw, members in groups:
        ys = filter_sequences([xs[i] for i in members], method=tkf if tobit else kf,
                              masks=[_valid_points(xs[i], masks[i]) for i in members], **kw)
        for i, y in zip(members, ys):
            out[i] = y
    return out


# ---------------------------------------------------------------------------------------------
# Internals. Every constant is a (C,) array, because on arrays of a few dozen channels numpy's
# array–array operations take half the time of array–scalar ones, and the loop over time is
# nothing but such operations.

class _Constants:
    """Model scalars broadcast to the channel shape: σ, r, Δt terms, Q entries, 0, 1, …"""

    def __init__(self, shape, *, sigma, r=None, dt=1.0, Q=None):
        Q = np.zeros((2, 2)) if Q is None else Q

        def full(value):
            return np.broadcast_to(np.asarray(value, dtype=np.float64), shape).copy()
        self.sigma = full(sigma)                        # σ = √r [mm]
        self.inv_sigma = 1.0 / self.sigma
        self.r = self.sigma * self.sigma if r is None else full(r)   # r = σ² [mm²]
        self.dt, self.two_dt, self.dt2 = full(dt), full(2 * dt), full(dt * dt)
        self.q00, self.q01, self.q11 = full(Q[0, 0]), full(Q[0, 1]), full(Q[1, 1])
        self.zero, self.one = full(0.0), full(1.0)
        self.p_un_min = full(P_UN_MIN)
        # the same for the stacked limits (T_L, T_U): shape (2, C)
        self.inv_sigma_ab = np.stack([self.inv_sigma, self.inv_sigma])
        self.minus_half_ab, self.inv_sqrt_2pi_ab = (np.stack([full(v), full(v)])
                                                    for v in (-0.5, _INV_SQRT_2PI))


def _predict(p, v, ppp, ppv, pvv, c: _Constants):
    """x⁻ = A·x and P⁻ = A·P·Aᵀ + Q, written out for A = [[1, Δt], [0, 1]]."""
    return (p + c.dt * v, v,
            ppp + c.two_dt * ppv + c.dt2 * pvv + c.q00,
            ppv + c.dt * pvv + c.q01,
            pvv + c.q11)


def _censored_moments(limits, z, c: _Constants):
    """p_un, max(p_un, P_UN_MIN), E[y] − z and R̃ of the censored measurement (module docstring).

    ``limits`` is (2, C) = (T_L, T_U): a and b go through Φ and φ together, one numpy call for
    both, which matters when the channels are few."""
    ab = (limits - z) * c.inv_sigma_ab                                # (a, b)
    cdf = ndtr(ab)                                                    # (Φ(a), Φ(b))
    pdf = np.exp(c.minus_half_ab * ab * ab) * c.inv_sqrt_2pi_ab       # (φ(a), φ(b))
    p_un = cdf[1] - cdf[0]
    p_safe = np.maximum(p_un, c.p_un_min)
    dpdf = pdf[0] - pdf[1]                                            # φ(a) − φ(b) = p_un·λ
    lam = dpdf / p_safe                                               # λ
    # E[y] = p_un·(z + σλ) + Φ(a)·T_L + (1 − Φ(b))·T_U. With T_L = z + σa, T_U = z + σb and
    # p_un + Φ(a) + (1 − Φ(b)) = 1 this is E[y] − z = σ·(p_un·λ + a·Φ(a) + b·(1 − Φ(b))),
    # exact and finite at the clamped "infinite" limits (a·Φ(a) = −huge·0 = 0).
    ab_cdf, ab_pdf = ab * cdf, ab * pdf                               # a·Φ(a), b·Φ(b); a·φ(a), …
    ey_minus_z = c.sigma * (dpdf + ab_cdf[0] + (ab[1] - ab_cdf[1]))
    r_tilde = c.r * (c.one + (ab_pdf[0] - ab_pdf[1]) / p_safe - lam * lam)   # R̃
    return p_un, p_safe, ey_minus_z, np.maximum(r_tilde, c.zero)


def _fixed_limits(lower, upper, shape):
    """(T_L, T_U) as a (2, C) array, or (T, 2, C) if they change over time; clamped to
    ±LIMIT_MAX_MM."""
    n_frames = shape[0]
    limits = []
    for name, value, default in (("lower", lower, -np.inf), ("upper", upper, np.inf)):
        value = np.asarray(default if value is None else value, dtype=np.float64)
        if np.isnan(value).any():
            raise ValueError(f"tkf: {name} contains NaN; use ±inf (or None) for no limit.")
        try:
            full = np.broadcast_to(value, shape).reshape(n_frames, -1)
        except ValueError:
            raise ValueError(f"tkf: {name} of shape {value.shape} does not broadcast to the "
                             f"measurements' shape {tuple(shape)}.") from None
        limits.append(np.clip(full, -LIMIT_MAX_MM, LIMIT_MAX_MM))
    lo, hi = limits
    if (lo > hi).any():
        raise ValueError("tkf: lower > upper somewhere; the limits must satisfy lower ≤ upper (mm).")
    if (lo == lo[:1]).all() and (hi == hi[:1]).all():
        return np.stack([lo[0], hi[0]])
    return np.stack([lo, hi], axis=1)


class _Measurements:
    """The measurements as (T, C) float64 with their weights, first samples and constants."""

    def __init__(self, z, mask, fps, q, r, v0_std_mm_s):
        _check_model(fps, q, r, v0_std_mm_s)
        z = np.asarray(z, dtype=np.float64)
        if z.ndim < 1 or z.shape[0] == 0:
            raise ValueError("Kalman filter: z must be (T, ...) with T ≥ 1 frames (mm); got shape "
                             f"{z.shape}.")
        self.shape, self.n_frames = z.shape, z.shape[0]
        y = z.reshape(self.n_frames, -1)
        valid = np.isfinite(y)
        if mask is not None:
            valid &= expand_mask(mask, z.shape, "mask").reshape(self.n_frames, -1)
        self.valid = valid
        self.y = np.where(valid, y, 0.0)         # a missing sample has weight 0: its value is unused
        self.w = valid.astype(np.float64)
        self.n_channels = y.shape[1]
        self.first = np.where(valid.any(axis=0), valid.argmax(axis=0), self.n_frames)
        self.starts = {int(k): np.flatnonzero(self.first == k)
                       for k in np.unique(self.first[self.first < self.n_frames])}
        self.fps, self.q, self.r, self.v0_var = fps, q, float(r), float(v0_std_mm_s) ** 2
        _, Q = constant_velocity_model(fps, q)
        self.constants = _Constants(self.n_channels, sigma=np.sqrt(r), r=r, dt=1.0 / fps, Q=Q)

    def initial_state(self):
        """p, v, P_pp, P_pv, P_vv before any sample: finite placeholders, replaced by start()."""
        n = self.n_channels
        return (np.zeros(n), np.zeros(n), np.full(n, self.r), np.zeros(n),
                np.full(n, self.v0_var))

    def start(self, k, p, v, ppp, ppv, pvv):
        """x⁺ = (y, 0), P⁺ = diag(r, v0²) in place for the channels whose first sample is k."""
        channels = self.starts[k]
        p[channels] = self.y[k, channels]
        v[channels] = 0.0
        ppp[channels] = self.r
        ppv[channels] = 0.0
        pvv[channels] = self.v0_var

    def record(self, k, out, history, p, v, ppp, ppv, pvv):
        """After the update of step k: start the channels whose first sample is k (in place),
        then store the output and, for the smoother, the posterior."""
        if k in self.starts:
            self.start(k, p, v, ppp, ppv, pvv)
        out[k] = p
        if history is not None:
            history[k] = (p, v, ppp, ppv, pvv)

    def outputs(self, rts):
        """The (T, C) output and, for the smoother, the (T, 5, C) posteriors."""
        history = np.empty((self.n_frames, 5, self.n_channels)) if rts else None
        return np.empty((self.n_frames, self.n_channels)), history

    def finish(self, out, history, max_gap_s):
        """Smooth if asked, blank the frames before each channel's first sample and the runs
        of missing samples longer than ``max_gap_s`` [s], reshape."""
        if history is not None:
            out = _rts_positions(history, self.fps, self.q)
        out[np.arange(self.n_frames)[:, None] < self.first[None, :]] = np.nan
        out[long_gaps(self.valid, self.fps, max_gap_s)] = np.nan
        return out.reshape(self.shape)


def _rts_positions(history, fps, q):
    """Rauch–Tung–Striebel backward pass over the posteriors ``history`` (T, 5, C); positions.

    The smoother gain C_k = P_k Aᵀ (P⁻_{k+1})⁻¹ depends on the filtered covariances only, so it
    is computed for every frame at once, written out for the 2 × 2 case like :func:`_predict`;
    the backward loop then only carries the smoothed state x̂ˢ_k = x̂_k + C_k (x̂ˢ_{k+1} −
    A x̂_k). The smoothed covariance is not needed for the positions and is not computed."""
    _, Q = constant_velocity_model(fps, q)
    dt = 1.0 / fps
    p, v, ppp, ppv, pvv = (history[:-1, i] for i in range(5))            # (T − 1, C) each
    # P⁻_{k+1} = A P_k Aᵀ + Q and P_k Aᵀ, for every k < T − 1
    m00 = ppp + 2.0 * dt * ppv + dt * dt * pvv + Q[0, 0]
    m01 = ppv + dt * pvv + Q[0, 1]
    m11 = pvv + Q[1, 1]
    det = m00 * m11 - m01 * m01
    pa00, pa10 = ppp + dt * ppv, ppv + dt * pvv                          # (P Aᵀ)[:, 0]
    c00 = (pa00 * m11 - ppv * m01) / det                                 # (P Aᵀ)[:, 1] = ppv, pvv
    c01 = (ppv * m00 - pa00 * m01) / det
    c10 = (pa10 * m11 - pvv * m01) / det
    c11 = (pvv * m00 - pa10 * m01) / det
    pred_p = p + dt * v                                                   # A x̂_k
    out = np.empty(history[:, 0].shape)
    ps, vs = history[-1, 0].copy(), history[-1, 1].copy()                 # smoothed at T − 1
    out[-1] = ps
    for k in range(len(p) - 1, -1, -1):
        e_p, e_v = ps - pred_p[k], vs - v[k]
        ps = p[k] + c00[k] * e_p + c01[k] * e_v
        vs = v[k] + c10[k] * e_p + c11[k] * e_v
        out[k] = ps
    return out


def _check_model(fps, q, r, v0_std_mm_s):
    for name, value, unit in (("fps", fps, "Hz"), ("q", q, "mm²/s³"), ("r", r, "mm²"),
                              ("v0_std_mm_s", v0_std_mm_s, "mm/s")):
        if not (isinstance(value, (int, float, np.floating, np.integer)) and np.isfinite(value)
                and value > 0):
            raise ValueError(f"Kalman filter: {name} must be a positive finite number in {unit}, "
                             f"got {value!r}.")


def _check_max_gap(max_gap_s):
    if max_gap_s is None:
        return
    if not (isinstance(max_gap_s, (int, float, np.floating, np.integer))
            and not isinstance(max_gap_s, bool) and max_gap_s >= 0):
        raise ValueError("max_gap_s must be None or a number of seconds ≥ 0 (inf: bridge every "
                         f"gap), got {max_gap_s!r}.")


def _valid_points(x, mask) -> np.ndarray:
    """(T, J) bool: the point has three finite coordinates and is True in ``mask`` (if given)."""
    valid = np.isfinite(x).all(axis=-1)
    return valid if mask is None else valid & expand_mask(mask, valid.shape, "mask")


def expand_mask(mask, shape, name):
    """Broadcast a mask whose shape is a leading part of ``shape`` (e.g. (T, J) for (T, J, 3))."""
    mask = np.asarray(mask)
    if mask.dtype != bool:
        raise ValueError(f"{name} must be a bool array (False = missing), got dtype {mask.dtype}.")
    if mask.shape != tuple(shape[:mask.ndim]):
        raise ValueError(f"{name} of shape {mask.shape} does not match the data's shape "
                         f"{tuple(shape)}: it must be the data's shape or a leading part of it.")
    return np.broadcast_to(mask.reshape(mask.shape + (1,) * (len(shape) - mask.ndim)), shape)
