"""Capture defects that real optical motion capture has: noise, occlusion gaps, label swaps
between neighbouring markers, and spikes. Frame ranges are ``[start, end)`` (end exclusive)."""

from __future__ import annotations

import numpy as np


def inject(markers: np.ndarray, *, names: list[str], groups: dict[str, list[str]], rest: np.ndarray,
           rate: float, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Return observed markers and the record of what was done to them.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Clean positions (world coordinates, mm).
    names, groups
        Labels and motion groups (head / upper / lips).
    rest : ndarray, shape (n_markers, 3)
        Rest positions (head coordinates), to find each marker's nearest neighbours.
    rate : float
        Frame rate, Hz.
    rng : Generator

    Returns
    -------
    observed : ndarray, shape (n_frames, n_markers, 3)
        With noise (0.2-0.5 mm per marker), NaN gaps, swapped labels and spikes.
    record : dict
        ``noise_mm`` (per-marker sigma list), ``gaps`` [[marker, start, end]], ``swaps``
        [[marker_a, marker_b, start, end]], ``spikes`` [[marker, frame]].
    """
    n, m, _ = markers.shape
    group_of = {lab: g for g, labs in groups.items() for lab in labs}
    sigma = rng.uniform(0.2, 0.5, m)
    obs = markers + rng.normal(size=markers.shape) * sigma[None, :, None]
    dur = n / rate

    def pick(weights: dict[str, float]) -> int:
        w = np.array([weights[group_of[lab]] for lab in names], float)
        return int(rng.choice(m, p=w / w.sum()))

    gaps: list[list] = []
    # short occlusions (< 0.25 s), mostly lips and upper face; head markers rarely
    for _ in range(rng.poisson(1.2 * dur)):
        length = int(rng.integers(max(2, int(0.03 * rate)), int(0.25 * rate)))
        k = pick({"lips": 0.6, "upper": 0.37, "head": 0.03})
        start = int(rng.integers(1, max(2, n - length - 1)))
        gaps.append([names[k], start, min(n, start + length)])
    # long occlusions (0.3-1 s): a hand or the lips hiding markers
    for _ in range(rng.poisson(0.25 * dur)):
        length = int(rng.integers(int(0.3 * rate), int(1.0 * rate) + 1))
        if length >= n - 2:
            continue
        k = pick({"lips": 0.7, "upper": 0.3, "head": 0.0})
        start = int(rng.integers(1, n - length))
        gaps.append([names[k], start, start + length])
    # label swaps between neighbouring markers of the same group, for some frames
    swaps: list[list] = []
    if rng.random() < 0.35:
        k = pick({"lips": 0.6, "upper": 0.4, "head": 0.0})
        same = [i for i, lab in enumerate(names) if group_of[lab] == group_of[names[k]] and i != k]
        d = np.linalg.norm(rest[same] - rest[k], axis=1)
        j = same[int(np.argmin(d))]
        length = int(rng.integers(int(0.05 * rate), int(0.3 * rate)))
        if length < n - 2:
            start = int(rng.integers(1, n - length))
            obs[start:start + length, [k, j]] = obs[start:start + length, [j, k]]
            swaps.append([names[k], names[j], start, start + length])
    for lab, s, e in gaps:
        obs[s:e, names.index(lab)] = np.nan
    # spikes: one-frame jumps of 5-20 mm, where the marker is seen
    spikes: list[list] = []
    for _ in range(rng.poisson(0.6)):
        k = pick({"lips": 0.5, "upper": 0.4, "head": 0.1})
        f = int(rng.integers(0, n))
        v = rng.normal(size=3)
        if np.isfinite(obs[f, k]).all():
            obs[f, k] += rng.uniform(5.0, 20.0) * v / np.linalg.norm(v)
            spikes.append([names[k], f])
    record = {"noise_mm": [round(float(s), 4) for s in sigma], "gaps": gaps, "swaps": swaps,
              "spikes": spikes, "frame_ranges": "[start, end) frames, end exclusive"}
    return obs, record
