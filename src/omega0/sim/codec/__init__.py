"""Fitting the motion codec (`omega0 sim fit-controller`): its training data and its training loop.

Training samples are (reference window (W, 33), proprio (33,)) pairs. They come from:

- synthetic smooth whole-body motions (`synthetic_motions`): knot-interpolated joint
  excursions within the G1's joint limits, a stepping gait whose amplitude follows the
  commanded base speed, turning, and squatting (pelvis height), with still segments;
- expert motions (`expert_samples`): the task experts' reference windows and the world's
  proprioception while the world tracks them (when omega0.sim.experts is available).

The proprio of a synthetic sample is the previous reference frame plus tracking noise
(the World follows its target within velocity limits, so the current pose lags the
reference by about one frame); a fraction of samples start far from the reference, as at
the first step of an episode.
"""

from omega0.sim.codec.fit import (
    FitConfig,
    consecutive_samples,
    fit_codec,
    fit_normalization,
    freeze_latent,
    reconstruction_error,
    same_latents,
    with_new_decoder,
)
from omega0.sim.codec.motion import (
    frame_to_proprio,
    frame_to_proprio_inverse,
    g1_joint_limits,
    synthetic_motion,
    synthetic_samples,
    windows_from_motion,
)
from omega0.sim.codec.pipeline import SOURCES, FitControllerConfig, fit_controller, format_report
from omega0.sim.codec.samples import (
    closed_loop_samples,
    expert_codec_samples,
    expert_samples,
    human_samples,
    synthetic_tracking_error,
)

__all__ = ["SOURCES", "FitConfig", "FitControllerConfig", "closed_loop_samples", "consecutive_samples",
           "expert_codec_samples", "expert_samples", "fit_codec", "fit_controller", "fit_normalization",
           "format_report", "frame_to_proprio", "frame_to_proprio_inverse", "freeze_latent", "g1_joint_limits",
           "human_samples", "reconstruction_error", "same_latents", "synthetic_motion", "synthetic_samples",
           "synthetic_tracking_error", "windows_from_motion", "with_new_decoder"]
