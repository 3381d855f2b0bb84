"""The cleaning pipeline of one take: rigid head motion, spikes, swaps, gaps, low-pass.

Order matters: a robust rigid fit to the head markers comes first (one bad head marker cannot
move it), so that spikes and label swaps are looked for in head coordinates, where fast head
motion no longer hides them; spikes are cut to one-frame gaps and swaps undone; gaps are filled
in head coordinates (where the remaining motion is the face's own low-rank deformation); the
fast part of the head motion is then re-estimated from every marker, and finally the markers
are low-passed in head coordinates with a zero-phase filter.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from animepipe.capture.clean import filter as flt
from animepipe.capture.clean import gaps, rigid, swaps
from animepipe.params import known_fields, section
from animepipe.track import Track, interp_gaps

log = logging.getLogger(__name__)


@section("clean")
@dataclass(frozen=True)
class CleanParams:
    """Cleaning settings (config section ``clean``; see ``data_schemas/config.schema.yaml``)."""

    spline_max_gap_s: float = 0.05
    max_gap_s: float = 1.0
    lowrank_energy: float = 0.999
    lowrank_max_rank: int = 30
    lowrank_iterations: int = 2
    lowrank_noise_factor: float | None = 4.0
    lowrank_rigid_modes: bool = True
    local_predictors: int = 10
    ramp_frames: int = 0
    spline_context: int = 12
    lowpass_hz: float = 12.0
    head_lowpass_hz: float = 0.0
    head_refine_iterations: int = 1
    filter_order: int = 4
    spike_min_mm: float = 3.0
    spike_sigma: float = 3.0
    swap_neighbours: int = 4
    swap_min_flip_mm: float = 1.5
    swap_min_frames: int = 1
    swap_min_jump_ratio: float = 0.6
    head_scale_mm: float = 1.0

    @classmethod
    def from_config(cls, cfg: dict) -> CleanParams:
        return cls(**known_fields(cls, cfg.get("clean", {})))


@dataclass
class CleanReport:
    """QC facts of one cleaning run (one row of the QC table)."""

    values: dict[str, Any] = field(default_factory=dict)
    swaps: list[swaps.Swap] = field(default_factory=list)
    spikes: np.ndarray | None = None
    filled: np.ndarray | None = None  # (n_frames, n_markers) bool: frames that were filled


def clean_track(track: Track, *, params: CleanParams) -> tuple[Track, CleanReport]:
    """Clean one raw take.

    Parameters
    ----------
    track : Track
        Raw markers in world coordinates (mm, NaN gaps), ``groups`` set (``head`` needed).
    params : CleanParams

    Returns
    -------
    cleaned : Track
        Markers in head coordinates, gap-free and filtered; ``head`` the per-frame rigid
        transform head -> world (n_frames, 4, 4). ``meta`` and ``groups`` are kept.
    report : CleanReport
    """
    t0 = time.perf_counter()
    x = track.markers
    f, m, _ = x.shape
    visible = ~np.isnan(x).any(axis=2)
    rep = CleanReport()
    v = rep.values
    v["n_frames"], v["n_markers"], v["rate_hz"] = f, m, float(track.rate)
    v["gap_percent"] = round(100.0 * float((~visible).mean()), 4)

    # 1. rigid head motion from the head markers, per frame (robust: a spike or a swap on one
    # head marker does not move it)
    hi = track.index("head")

    def head_fit(x, visible):
        ref = rigid.reference_shape(x[:, hi], visible[:, hi], scale_mm=params.head_scale_mm)
        rot, trans, res, ok = rigid.robust_fit(ref, x[:, hi], visible[:, hi], scale_mm=params.head_scale_mm)
        if not ok.all():
            rot, trans = _interpolate_pose(rot, trans, ok)
        return ref, rot, trans, res, ok

    ref, rot, trans, res, ok = head_fit(x, visible)

    # 2. spikes become one-frame gaps; found in head coordinates, where fast head motion is gone
    spikes = flt.find_spikes(
        rigid.apply_inverse(rot, trans, x), min_mm=params.spike_min_mm, n_sigma=params.spike_sigma
    )
    x = x.copy()
    x[spikes] = np.nan
    visible &= ~spikes
    v["spikes_removed"] = int(spikes.sum())

    # 3. label swaps, from the pairs' vectors in head coordinates (world positions are swapped back)
    _, found = swaps.detect_swaps(
        rigid.apply_inverse(rot, trans, x),
        visible,
        k=params.swap_neighbours,
        min_flip_mm=params.swap_min_flip_mm,
        min_frames=params.swap_min_frames,
        min_jump_ratio=params.swap_min_jump_ratio,
    )
    x = swaps.apply_swaps(x, found)
    visible = ~np.isnan(x).any(axis=2)
    rep.spikes = swaps.apply_swaps(spikes, found)
    rep.swaps = found
    v["swaps_repaired"] = len(found)
    v["swap_frames"] = int(sum(s.end - s.start + 1 for s in found))
    head_set = set(hi.tolist())
    if spikes[:, hi].any() or any({s.a, s.b} & head_set for s in found):
        ref, rot, trans, res, ok = head_fit(x, visible)  # without the bad head-marker frames
    r_ok = res[visible[:, hi]]
    v["rigid_rms_mm"] = round(float(np.sqrt(np.mean(r_ok**2))), 4) if r_ok.size else float("nan")
    v["rigid_max_mm"] = round(float(r_ok.max()), 4) if r_ok.size else float("nan")
    v["head_outliers"] = int((r_ok > 5 * params.head_scale_mm).sum())
    v["head_unfitted_frames"] = int((~ok).sum())

    # 4. gaps, in the per-frame head coordinates: the remaining motion is the face's low-rank
    # deformation (plus the fit's small rigid error, which the predictor markers share)
    rate = track.rate

    h, rep_fill = gaps.fill_gaps(
        rigid.apply_inverse(rot, trans, x),
        visible,
        spline_max_frames=int(round(params.spline_max_gap_s * rate)),
        max_gap_frames=int(round(params.max_gap_s * rate)),
        energy=params.lowrank_energy,
        max_rank=params.lowrank_max_rank,
        n_iter=params.lowrank_iterations,
        ramp_frames=params.ramp_frames,
        spline_context=params.spline_context,
        noise_factor=params.lowrank_noise_factor,
        rigid_modes=params.lowrank_rigid_modes,
        local_predictors=params.local_predictors,
        spline_smoothing=_spline_penalty(rate, params.lowpass_hz),
    )

    # 4b. frames where no marker at all was seen (a video frame with no face, a dropout of the
    # whole capture) have nothing to regress from: the low-rank fill of a long whole-frame gap
    # can land far from any real pose. They carry no measurement, so they get the plainest
    # motion consistent with the frames around them: a straight line in head coordinates.
    empty = ~visible.any(axis=1)
    v["frames_bridged"] = int(empty.sum()) if (~empty).any() else 0
    if v["frames_bridged"]:
        h = bridge_frames(h, empty)

    # 5. the head motion's fast part from every marker: the face deforms smoothly, so whatever
    # moves the low-passed head coordinates off the observations from frame to frame is rigid.
    # This cuts the per-frame noise of a fit to a handful of head markers several-fold. (Filling
    # the gaps again in the refined frame was tried: no better, as the fill carries the rigid error.)
    world = rigid.apply(rot, trans, h)
    for _ in range(params.head_refine_iterations):
        smooth = flt.lowpass(
            rigid.apply_inverse(rot, trans, world),
            rate=rate,
            cutoff_hz=params.lowpass_hz,
            order=params.filter_order,
        )
        rot, trans = rigid.refine_fit(smooth, x, visible, scale_mm=params.head_scale_mm)
        seen = visible.sum(axis=1) >= 3  # a frame with fewer seen markers has no pose of its own
        if not seen.all() and seen.any():
            rot, trans = _interpolate_pose(rot, trans, seen)
    if rep_fill.over_max:
        log.warning("%d gap(s) longer than %.2f s were reconstructed", rep_fill.over_max, params.max_gap_s)
    rep.filled = ~visible
    v.update(
        gaps=rep_fill.gaps,
        gaps_spline=rep_fill.spline,
        gaps_lowrank=rep_fill.lowrank,
        gaps_local=rep_fill.local,
        gaps_over_max=rep_fill.over_max,
        frames_filled=rep_fill.frames_filled,
        longest_gap_s=round(rep_fill.longest_frames / rate, 4),
        lowrank_rank=rep_fill.rank,
    )

    # 6. optional zero-phase low-pass of the head motion, then of the markers in that head frame;
    # rigid_final_rms_mm: the final head motion's residual at the head markers
    if params.head_lowpass_hz > 0:
        q = flt.lowpass(
            rigid.to_quaternion(rot), rate=rate, cutoff_hz=params.head_lowpass_hz, order=params.filter_order
        )
        trans = flt.lowpass(trans, rate=rate, cutoff_hz=params.head_lowpass_hz, order=params.filter_order)
        rot = rigid.from_quaternion(q)
    fit_res = flt.norm3(x[:, hi] - rigid.apply(rot, trans, ref))[visible[:, hi]]
    v["rigid_final_rms_mm"] = round(float(np.sqrt(np.mean(fit_res**2))), 4) if fit_res.size else float("nan")
    h = flt.lowpass(
        rigid.apply_inverse(rot, trans, world),
        rate=rate,
        cutoff_hz=params.lowpass_hz,
        order=params.filter_order,
    )
    head = rigid.to_homogeneous(rot, trans)
    log.debug("cleaned %d frames x %d markers in %.3f s", f, m, time.perf_counter() - t0)
    return track.with_markers(h, head=head), rep


def bridge_frames(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Frames ``bad`` of ``x`` replaced by linear interpolation between the nearest good ones.

    Parameters
    ----------
    x : ndarray, shape (n_frames, ...)
        Per-frame values (e.g. markers in head coordinates, mm).
    bad : ndarray of bool, shape (n_frames,)
        Frames to replace; before the first or after the last good frame the nearest good frame
        is held. At least one frame must be good.

    Returns
    -------
    ndarray, same shape as ``x`` (a copy).
    """
    bad = np.asarray(bad, dtype=bool)
    if bad.all():
        raise ValueError("no good frame to bridge from")
    return interp_gaps(x, bad)


def _spline_penalty(rate: float, cutoff_hz: float) -> float | None:
    """Smoothing-spline penalty that passes what the low-pass passes (None: interpolate)."""
    if cutoff_hz <= 0:
        return None
    return float((rate / (2 * np.pi * cutoff_hz)) ** 4)


def _interpolate_pose(rot: np.ndarray, trans: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses of frames without three head markers, interpolated from the fitted ones."""
    t = np.arange(len(ok))
    q = rigid.to_quaternion(rot[ok])
    qi = np.stack([np.interp(t, t[ok], q[:, j]) for j in range(4)], axis=1)
    ti = np.stack([np.interp(t, t[ok], trans[ok, j]) for j in range(3)], axis=1)
    return rigid.from_quaternion(qi), ti
