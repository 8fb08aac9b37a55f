"""Enhancement baselines of the paper (FORMATS.md §5): Kalman filters here; the autoencoder and
the TKF-assisted / TKF-refined paradigms live in their own modules.

Pure array functions: (T, ...) float arrays in mm in, float64 arrays in mm out.
"""
from mhad_ext.enhance.kalman import (
    AdaptiveLimits,
    adaptive_half_width_mm,
    censored_moments,
    constant_velocity_model,
    filter_sequences,
    kf,
    tkf,
    white_acceleration_q,
)

__all__ = ["AdaptiveLimits", "adaptive_half_width_mm", "censored_moments",
           "constant_velocity_model", "filter_sequences", "kf", "tkf", "white_acceleration_q"]
