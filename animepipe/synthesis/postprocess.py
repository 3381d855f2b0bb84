"""Post-processing of a searched anime sequence (paper section 4.3).

Three steps turn the chosen anime nodes into one continuous motion:

1. **Time-warping**: DTW between the input's prosody curve of a phoneme and the node's
   prosody curve; the warp is applied to the node's motion curves.
2. **Blending**: consecutive nodes that follow a graph edge join as they were recorded. A
   jump is joined with a *transition example* (a connected pair of nodes in the graph with
   the same two phonemes, time-warped to the same frames, cross-blended with a hat weight
   that reaches 1 at the joint); without one, each side is extended by the frames that
   follow / precede it in the database (or by its velocity) and the two are cross-blended
   linearly over the overlap. The paper blends over both whole segments; ``blend_frames``
   limits the cross-blend to a window around the joint (an extension: on the demo database a
   75 ms window beat whole segments both in a leave-one-sentence-out test on the training
   utterances and on the held-out ones).
3. **Smoothing**: a zero-phase low-pass filter per independent component whose cut-off is
   learned from the database (:class:`LowPassSmoother`: the frequency below which 99% of the
   component's energy lies).

All curves are coefficient matrices of shape (n_frames, k) at the motion frame rate.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError
from animepipe.synthesis.params import SmoothingParams, SynthesisParams

#: the time-warps of :func:`stitch` (config ``synthesis.warp``)
WARPS = ("dtw", "linear")

log = logging.getLogger(__name__)

SMOOTHER_FORMAT = "animepipe.smoother/1"


# ------------------------------------------------------------------------ time-warping
def warp_path(target: np.ndarray, source: np.ndarray) -> np.ndarray:
    """DTW alignment of a node's prosody curve onto the input's.

    Parameters
    ----------
    target : ndarray, shape (m, d)
        The input's prosody over the phoneme (m frames).
    source : ndarray, shape (n, d)
        The node's prosody (n frames).

    Returns
    -------
    path : ndarray of int, shape (L, 2)
        Pairs (target frame, source frame), monotone, from (0, 0) to (m - 1, n - 1).
    """
    from animepipe.dtw import dtw

    target = np.asarray(target, dtype=np.float64)
    source = np.asarray(source, dtype=np.float64)
    if target.shape[0] == 0 or source.shape[0] == 0:
        raise ValueError("cannot time-warp an empty curve")
    if target.shape[0] == 1 or source.shape[0] == 1:
        # DTW of a single frame is trivial: every frame pairs with it.
        m, n = target.shape[0], source.shape[0]
        if m == 1:
            return np.stack([np.zeros(n, dtype=np.int64), np.arange(n)], axis=1)
        return np.stack([np.arange(m), np.zeros(m, dtype=np.int64)], axis=1)
    _, path = dtw(target, source)
    return np.asarray(path, dtype=np.int64)


def linear_path(m: int, n: int) -> np.ndarray:
    """A uniform time scaling of n source frames onto m target frames, as a path (m, 2)."""
    j = np.rint(np.arange(m) * (n - 1) / max(m - 1, 1)).astype(np.int64)
    return np.stack([np.arange(m, dtype=np.int64), j], axis=1)


def apply_warp(motion: np.ndarray, path: np.ndarray, n_target: int) -> np.ndarray:
    """Resample a node's motion onto the input's frames along a DTW path.

    Each target frame takes the mean of the source frames the path pairs it with.

    Parameters
    ----------
    motion : ndarray, shape (n, k)
        The node's motion curves.
    path : ndarray of int, shape (L, 2)
        From :func:`warp_path`.
    n_target : int
        m, the number of input frames.

    Returns
    -------
    ndarray, shape (m, k)
    """
    motion = np.asarray(motion, dtype=np.float64)
    ti, si = path[:, 0], path[:, 1]
    out = np.zeros((n_target, motion.shape[1]))
    np.add.at(out, ti, motion[si])
    counts = np.bincount(ti, minlength=n_target).astype(np.float64)
    if np.any(counts == 0):
        raise ValueError("warp path does not cover every target frame")
    return out / counts[:, None]


def time_warp(motion: np.ndarray, *, source_prosody: np.ndarray, target_prosody: np.ndarray) -> np.ndarray:
    """Time-warp a node's motion (n, k) to the input's m frames; returns (m, k)."""
    path = warp_path(target_prosody, source_prosody)
    return apply_warp(motion, path, np.asarray(target_prosody).shape[0])


# ---------------------------------------------------------------------------- blending
def hat_weights(n_left: int, n_right: int) -> np.ndarray:
    """The paper's piece-wise linear blend weight around a joint.

    Rises from 0 at the start of the left segment to 1 at the joint, then falls to 0 at the
    end of the right segment (frame centres), shape (n_left + n_right,).
    """
    left = (np.arange(n_left) + 0.5) / n_left
    right = (n_right - np.arange(n_right) - 0.5) / n_right
    return np.concatenate([left, right])


def example_blend(anime: np.ndarray, example: np.ndarray, *, joint: int) -> np.ndarray:
    """Blend ``<a_i.A, a_i+1.A>`` towards a time-warped transition example ``<a_m.A, a_n.A>``.

    Parameters
    ----------
    anime, example : ndarray, shape (p + q, k)
        The two concatenated curve sets over the same frames.
    joint : int
        p, the first frame of the right segment.
    """
    w = hat_weights(joint, anime.shape[0] - joint)[:, None]
    return (1.0 - w) * anime + w * example


def extend_by_velocity(motion: np.ndarray, n: int, *, after: bool, n_velocity: int = 3) -> np.ndarray:
    """``n`` frames continuing a curve past its end (``after``) or before its start.

    The velocity is the mean frame difference over the last (first) ``n_velocity`` frames.

    Returns
    -------
    ndarray, shape (n, k)
    """
    motion = np.asarray(motion, dtype=np.float64)
    if n <= 0:
        return np.zeros((0, motion.shape[1]))
    if not after:
        return extend_by_velocity(motion[::-1], n, after=True, n_velocity=n_velocity)[::-1]
    tail = motion[-(n_velocity + 1) :]
    v = np.diff(tail, axis=0).mean(axis=0) if tail.shape[0] > 1 else np.zeros(motion.shape[1])
    return motion[-1] + v[None, :] * np.arange(1, n + 1)[:, None]


def overlap_blend(left: np.ndarray, after: np.ndarray, before: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The paper's fallback join: ``A'_i = <a_i.A, A_i+>`` and ``A'_i+1 = <A_i+1-, a_i+1.A>``.

    Parameters
    ----------
    left : ndarray, shape (p, k)
        a_i.A.
    after : ndarray, shape (q, k)
        The q frames that follow a_i in the database (or its velocity extension).
    before : ndarray, shape (p, k)
        The p frames that precede a_i+1 in the database (or its velocity extension).
    right : ndarray, shape (q, k)
        a_i+1.A.

    Returns
    -------
    ndarray, shape (p + q, k)
        ``(1 - w) A'_i + w A'_i+1`` with w rising linearly from 0 to 1 over the p + q frames.
    """
    a = np.concatenate([left, after])
    b = np.concatenate([before, right])
    n = a.shape[0]
    w = ((np.arange(n) + 0.5) / n)[:, None]
    return (1.0 - w) * a + w * b


@dataclass
class Join:
    """How one pair of consecutive segments was joined."""

    index: int  # the left segment's position in the path
    kind: str  # "edge" (graph edge), "example" (transition example), "extend" (fallback)
    example: tuple[int, int] | None = None


@dataclass
class Stitched:
    """Continuous curves of all groups for a searched path."""

    curves: dict[str, np.ndarray]  # group -> (T, k)
    bounds: np.ndarray  # (n_segments + 1,) frame boundaries of the segments
    joins: list[Join] = field(default_factory=list)


def _context(graph: Any, node: int, seg: np.ndarray, group: str, n: int, *, after: bool) -> np.ndarray:
    """n frames that follow (precede) a node in its recorded utterance, velocity-extended where
    the utterance runs out (the paper's fallback when a node has no child or parent)."""
    ctx = np.asarray(
        graph.frames_after(node, n, group) if after else graph.frames_before(node, n, group), dtype=np.float64
    )
    if ctx.shape[0] == 0:
        return extend_by_velocity(seg, n, after=after)
    missing = n - ctx.shape[0]
    if missing <= 0:
        return ctx
    # velocity from the recorded frames next to the node: seg + ctx in time order
    if after:
        run = np.concatenate([seg, ctx])
        return np.concatenate([ctx, extend_by_velocity(run, missing, after=True)])
    run = np.concatenate([ctx, seg])
    return np.concatenate([extend_by_velocity(run, missing, after=False), ctx])


def stitch(
    graph: Any,
    path: Sequence[int],
    targets: Sequence[np.ndarray],
    *,
    groups: Iterable[str],
    examples: bool = SynthesisParams.examples,
    select_group: str = "lips",
    blend: bool = SynthesisParams.blend,
    warp: str = SynthesisParams.warp,
    blend_frames: int | None = None,
) -> Stitched:
    """Time-warp and blend the motion of a searched node sequence into continuous curves.

    Parameters
    ----------
    graph : AnimeGraph
        Gives ``motion(i, group)`` (n_i, k), ``prosody(i)`` (n_i, 9), ``successor(i)``,
        ``phone_`` (n_nodes,), ``connected_pairs(pa, pb)`` (K, 2), ``frames_after(i, n, group)``
        / ``frames_before(i, n, group)`` and ``first_frames(group)`` / ``last_frames(group)``.
    path : sequence of int, length n
        The chosen node per input phoneme.
    targets : sequence of ndarray, each (m_i, 9)
        The input's prosody over each phoneme; m_i >= 1 frames.
    groups : iterable of str
        The motion groups to assemble (lips, upper, head): every group follows the same nodes
        and the same time warps.
    examples : bool
        Join jumps with transition examples where the graph has one (else always the fallback).
    select_group : str
        Group whose end frames choose among several transition examples (the closest pair).
    blend : bool
        False concatenates the warped segments without joining (for comparisons).
    warp : {"dtw", "linear"}
        ``dtw``: the paper's time-warping along the prosody curves; ``linear``: uniform
        scaling of each node to its phoneme's frames (an ablation).
    blend_frames : int, optional
        Cross-blend only this many frames on each side of a jump's joint (fewer where a
        segment is shorter); None blends over both whole segments as in the paper. A short
        window removes the discontinuity while keeping the chosen nodes' own motion away
        from the joint (an extension).

    Returns
    -------
    Stitched
        Curves of shape (sum m_i, k) per group, the segment frame boundaries and the joins.
    """
    path = [int(p) for p in path]
    groups = list(groups)
    if len(path) != len(targets):
        raise ValueError(f"{len(path)} nodes but {len(targets)} target prosody curves")
    lengths = np.array([t.shape[0] for t in targets], dtype=np.int64)
    if np.any(lengths < 1):
        raise ValueError("every phoneme needs at least one frame")
    bounds = np.concatenate([[0], np.cumsum(lengths)])

    if warp not in WARPS:
        raise ValueError(f"warp must be 'dtw' or 'linear', got {warp!r}")

    def warp_of(target: np.ndarray, node: int) -> np.ndarray:
        src = np.asarray(graph.prosody(node))
        if warp == "linear":
            return linear_path(target.shape[0], src.shape[0])
        return warp_path(target, src)

    # Time warps, one per node, shared by all groups.
    warps = [warp_of(t, a) for a, t in zip(path, targets)]
    segs = {
        g: [apply_warp(graph.motion(a, g), w, int(m)) for a, w, m in zip(path, warps, lengths)]
        for g in groups
    }
    curves = {g: np.concatenate(segs[g]) for g in groups}
    joins: list[Join] = []
    if not blend or len(path) < 2:
        return Stitched(curves, bounds, joins)

    phones = graph.phone_
    first = last = None
    for i in range(len(path) - 1):
        a, b = path[i], path[i + 1]
        if int(graph.successor(a)) == b:
            joins.append(Join(i, "edge"))
            continue
        s, j, e = bounds[i], bounds[i + 1], bounds[i + 2]
        if blend_frames is not None:  # blend window [s, e) around the joint j
            s, e = max(s, j - int(blend_frames)), min(e, j + int(blend_frames))
        s0, e0 = bounds[i], bounds[i + 2]
        pairs = (
            np.asarray(graph.connected_pairs(phones[a], phones[b]), dtype=np.int64).reshape(-1, 2)
            if examples
            else np.zeros((0, 2), dtype=np.int64)
        )
        if pairs.shape[0]:
            if pairs.shape[0] > 1:
                if first is None:
                    first = np.asarray(graph.first_frames(select_group))
                    last = np.asarray(graph.last_frames(select_group))
                d = np.linalg.norm(last[pairs[:, 0]] - last[a], axis=1) + np.linalg.norm(
                    first[pairs[:, 1]] - first[b], axis=1
                )
                m_node, n_node = (int(x) for x in pairs[int(np.argmin(d))])
            else:
                m_node, n_node = (int(x) for x in pairs[0])
            wm = warp_of(targets[i], m_node)
            wn = warp_of(targets[i + 1], n_node)
            for g in groups:
                # The example is warped onto both whole phonemes, then cut to the blend window.
                example = np.concatenate(
                    [
                        apply_warp(graph.motion(m_node, g), wm, j - s0),
                        apply_warp(graph.motion(n_node, g), wn, e0 - j),
                    ]
                )[s - s0 : e - s0]
                curves[g][s:e] = example_blend(curves[g][s:e], example, joint=j - s)
            joins.append(Join(i, "example", (m_node, n_node)))
        else:
            p, q = j - s, e - j
            for g in groups:
                left, right = curves[g][s:j], curves[g][j:e]
                after = _context(graph, a, left, g, q, after=True)
                before = _context(graph, b, right, g, p, after=False)
                curves[g][s:e] = overlap_blend(left, after, before, right)
            joins.append(Join(i, "extend"))
    return Stitched(curves, bounds, joins)


# --------------------------------------------------------------------------- smoothing
def energy_cutoff(
    curves: Iterable[np.ndarray], *, rate: float, energy: float = 0.99, n_fft: int | None = None
) -> np.ndarray:
    """Per component, the frequency below which ``energy`` of its (mean-removed) energy lies.

    Parameters
    ----------
    curves : iterable of ndarray, each (T_u, k)
        One curve set per utterance (so that joins between utterances add no energy).
    rate : float
        Frame rate in Hz.
    energy : float
        Fraction of the energy to keep, 0.99 in the paper.
    n_fft : int, optional
        FFT length (default: the next power of two of the longest curve, at least 256).

    Returns
    -------
    ndarray, shape (k,)
        Cut-off frequencies in Hz.
    """
    curves = [np.asarray(c, dtype=np.float64) for c in curves if np.asarray(c).shape[0] >= 4]
    if not curves:
        raise ValueError("no curve long enough to learn a cut-off from")
    k = curves[0].shape[1]
    longest = max(c.shape[0] for c in curves)
    n_fft = n_fft or max(256, 1 << int(np.ceil(np.log2(longest))))
    power = np.zeros((n_fft // 2 + 1, k))
    for c in curves:
        c = c[:n_fft]
        c = c - c.mean(axis=0)
        # A Hann taper keeps the utterance's ends from leaking energy into high frequencies.
        win = np.hanning(c.shape[0])[:, None]
        power += np.abs(np.fft.rfft(c * win, n=n_fft, axis=0)) ** 2
    freqs = np.fft.rfftfreq(n_fft, d=1.0 / rate)
    cum = np.cumsum(power, axis=0)
    total = cum[-1]
    out = np.empty(k)
    for j in range(k):
        if total[j] <= 0:
            out[j] = freqs[-1]
            continue
        out[j] = freqs[int(np.searchsorted(cum[:, j] / total[j], energy))]
    return out


class LowPassSmoother:
    """Zero-phase Butterworth low-pass per component, cut-offs learned from the database.

    Parameters
    ----------
    energy : float
        Fraction of each component's energy below the cut-off (0.99, paper section 4.3).
    order : int
        Butterworth order (applied forwards and backwards, so the effective order doubles).
    min_cutoff_hz : float
        Floor of the learned cut-offs, so that a nearly static component is not frozen.
    passband_gain : float
        Amplitude gain of the (forward-backward) filter at the learned cut-off: the cut-off is
        the top of the band to keep, so the filter's -3 dB point sits above it.

    Attributes
    ----------
    cutoffs_ : dict of str to ndarray, each (k,)
        Cut-off frequency in Hz per group and component.
    rate_ : float
        Frame rate the cut-offs were learned at, Hz.
    """

    def __init__(
        self, *, energy: float = SmoothingParams.energy, order: int = SmoothingParams.order,
        min_cutoff_hz: float = SmoothingParams.min_cutoff_hz,
        passband_gain: float = SmoothingParams.passband_gain,
    ):
        if not 0 < energy <= 1:
            raise ValueError(f"energy must be in (0, 1], got {energy}")
        if not 0 < passband_gain < 1:
            raise ValueError(f"passband_gain must be in (0, 1), got {passband_gain}")
        self.energy = float(energy)
        self.order = int(order)
        self.min_cutoff_hz = float(min_cutoff_hz)
        self.passband_gain = float(passband_gain)

    def corner_hz(self, cutoff_hz: np.ndarray) -> np.ndarray:
        """-3 dB frequency of the single-pass Butterworth that keeps ``passband_gain`` at the cut-off.

        After filtering forwards and backwards the gain is 1 / (1 + (f / f3) ** (2 N)).
        """
        ratio = (1.0 / self.passband_gain - 1.0) ** (-1.0 / (2 * self.order))
        return np.asarray(cutoff_hz, dtype=np.float64) * ratio

    def fit(self, curves: Mapping[str, Iterable[np.ndarray]], *, rate: float) -> LowPassSmoother:
        """Learn cut-offs from per-utterance curves: group -> iterable of (T_u, k) arrays."""
        self.rate_ = float(rate)
        self.cutoffs_ = {
            g: np.maximum(energy_cutoff(cs, rate=rate, energy=self.energy), self.min_cutoff_hz)
            for g, cs in curves.items()
        }
        return self

    def _check(self) -> None:
        if not hasattr(self, "cutoffs_"):
            raise RuntimeError("LowPassSmoother is not fitted")

    def filter(self, x: np.ndarray, *, group: str) -> np.ndarray:
        """Low-pass one group's curves, (T, k) -> (T, k); components above Nyquist/2 pass.

        scipy's ``sosfiltfilt`` of ``butter(order, corner / nyquist, output="sos")`` (odd
        extension of ``min(T - 1, 3 (2 n_sections + 1))`` frames), computed by
        :func:`animepipe.filters.sosfiltfilt` with the coefficients from
        :func:`animepipe.filters.butter_sos` (cached), so that a synthesis process does not
        import scipy.signal.
        """
        from animepipe.filters import butter_sos, sosfiltfilt

        self._check()
        x = np.asarray(x, dtype=np.float64)
        cut = self.cutoffs_[group]
        if x.shape[1] != cut.shape[0]:
            raise ValueError(f"group {group!r}: {x.shape[1]} components but {cut.shape[0]} cut-offs")
        out = x.copy()
        if x.shape[0] < 4:
            return out
        nyq = self.rate_ / 2.0
        for j, fc in enumerate(self.corner_hz(cut)):
            if fc >= 0.9 * nyq:
                continue
            sos, zi = butter_sos(self.order, float(fc / nyq), btype="low")
            pad = min(x.shape[0] - 1, 3 * (2 * len(sos) + 1))
            out[:, j] = sosfiltfilt(sos, zi, x[:, j], padlen=pad)
        return out

    def transform(self, curves: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Smooth every group present in both ``curves`` and the learned cut-offs."""
        self._check()
        return {
            g: (self.filter(c, group=g) if g in self.cutoffs_ else np.asarray(c, dtype=np.float64))
            for g, c in curves.items()
        }

    # --------------------------------------------------------------------------- I/O
    def to_dict(self) -> dict:
        self._check()
        return {
            "format": SMOOTHER_FORMAT,
            "energy": self.energy,
            "order": self.order,
            "min_cutoff_hz": self.min_cutoff_hz,
            "passband_gain": self.passband_gain,
            "rate": self.rate_,
            "cutoffs_hz": {g: [float(v) for v in c] for g, c in sorted(self.cutoffs_.items())},
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write the learned cut-offs as JSON, atomically."""
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | os.PathLike) -> LowPassSmoother:
        """Read a smoother written by :meth:`save`."""
        try:
            d = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(path, f"cannot read smoother: {exc}") from None
        if not isinstance(d, dict) or d.get("format") != SMOOTHER_FORMAT:
            raise InputError(path, "not an animepipe smoother file")
        try:
            obj = cls(
                energy=d["energy"],
                order=d["order"],
                min_cutoff_hz=d["min_cutoff_hz"],
                passband_gain=d["passband_gain"],
            )
            obj.rate_ = float(d["rate"])
            obj.cutoffs_ = {g: np.asarray(v, dtype=np.float64) for g, v in d["cutoffs_hz"].items()}
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"bad smoother file: {exc}") from None
        return obj
