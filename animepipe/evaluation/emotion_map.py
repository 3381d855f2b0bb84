"""Scoring emotion maps on recorded takes, and choosing their settings (paper section 5).

A map is judged where the truth is known: a take of a sentence in emotion a is mapped to
emotion b and compared, along a DTW alignment of the recordings (:func:`recorded_alignment`),
with a take of the same sentence recorded in b (:func:`evaluate_maps`); the unmapped take gives
the error to beat, and :class:`MeanShift` the baseline map. :func:`cross_validate` scores
candidate settings over training sentences (``animepipe bench emotion-map``). The maps
themselves are :mod:`animepipe.emotion.maps`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from itertools import product

import numpy as np

from animepipe.emotion.maps import as_path, face_matrix, face_names
from animepipe.track import Track
from animepipe.vocab import EMOTIONS

log = logging.getLogger(__name__)


def aligned_error(a: np.ndarray, b: np.ndarray, path: np.ndarray) -> float:
    """Mean marker distance (mm) between two face motions along a DTW path.

    Parameters
    ----------
    a, b : ndarray, shapes (n_a, n_markers, 3) and (n_b, n_markers, 3)
    path : ndarray, shape (L, 2)
    """
    p = as_path(path)
    d = np.linalg.norm(a[p[:, 0]] - b[p[:, 1]], axis=-1)
    return float(np.nanmean(d))


class MeanShift:
    """Baseline map: add the difference of the two emotions' mean face poses to every frame.

    The same interface as :class:`~animepipe.emotion.maps.EmotionMapper` for ``fit``/``apply``
    (whole-motion target only), so that both are scored by :func:`evaluate_maps` on the same
    correspondences.

    Attributes
    ----------
    names_ : list of str
        Face marker labels.
    means_ : dict of str to ndarray, shape (3 * n_face,)
        Mean face vector (mm) of each emotion over the training takes (each take weighs one).
    """

    def __init__(self, *, emotions: Sequence[str] = EMOTIONS):
        self.emotions = tuple(emotions)

    def fit(self, tracks_by_sentence: Mapping[str, Mapping[str, Sequence[Track]]]) -> MeanShift:
        takes = [(e, t) for d in tracks_by_sentence.values() for e, ts in d.items() for t in ts]
        self.names_ = face_names(takes[0][1])
        self.means_ = {e: np.mean([face_matrix(t, self.names_).mean(axis=0) for f, t in takes if f == e],
                                  axis=0) for e in self.emotions}
        return self

    def apply(self, track: Track, *, source: str, target: str) -> Track:
        idx = track.index(self.names_)
        markers = track.markers.copy()
        markers[:, idx] += (self.means_[target] - self.means_[source]).reshape(len(idx), 3)
        return track.with_markers(markers)


def recorded_alignment(xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """DTW path (L, 2) between two recorded face motions (n, 3 * n_face) mm, independent of any model.

    Each motion's mean pose is removed first, so that the static expression of an emotion
    does not pull the alignment; the same path serves every model and the unmapped error.
    """
    from animepipe.dtw import dtw

    return as_path(dtw(xa - xa.mean(axis=0), xb - xb.mean(axis=0))[1])


def evaluate_maps(mapper, sets: Mapping[str, Mapping[str, Sequence[Track]]], *,
                  paths: dict | None = None) -> dict:
    """Mapped and unmapped errors per ordered pair of emotions on test sentences.

    For every sentence, ordered pair (a, b) of its emotions and pair of takes, the take of a
    is mapped to b and compared with the take of b along :func:`recorded_alignment`.

    Parameters
    ----------
    mapper : EmotionMapper or MeanShift
        A fitted model.
    sets : dict sentence -> emotion -> list of Track
        The test sentences (their takes in each emotion).
    paths : dict, optional
        Cache of alignments keyed by the two utterances (filled on the way), so that several
        models scored on the same takes share the DTW.

    Returns
    -------
    dict with ``pairs`` {source: {target: {mapped_error_mm, unmapped_error_mm, ratio, n}}},
    ``mapped_error_mm``, ``unmapped_error_mm``, ``mapped_over_unmapped``, ``max_pair_ratio``
    and ``rows`` (list of (source, target, mapped, unmapped) per take pair).
    """
    paths = {} if paths is None else paths
    rows = []
    for by_emotion in sets.values():
        for a, b in product(mapper.emotions, repeat=2):
            if a == b or a not in by_emotion or b not in by_emotion:
                continue
            for ta, tb in product(by_emotion[a], by_emotion[b]):
                idx_a, idx_b = ta.index(mapper.names_), tb.index(mapper.names_)
                key = (ta.meta.get("utterance"), tb.meta.get("utterance"))
                if key not in paths or key[0] is None:
                    paths[key] = recorded_alignment(face_matrix(ta, mapper.names_),
                                                    face_matrix(tb, mapper.names_))
                out = mapper.apply(ta, source=a, target=b)
                mapped = aligned_error(out.markers[:, idx_a], tb.markers[:, idx_b], paths[key])
                unmapped = aligned_error(ta.markers[:, idx_a], tb.markers[:, idx_b], paths[key])
                rows.append((a, b, mapped, unmapped))
    if not rows:
        raise ValueError("no test sentence is spoken in two emotions")
    return summarize(rows)


def summarize(rows: Sequence[tuple[str, str, float, float]]) -> dict:
    """Per-pair and overall figures from (source, target, mapped mm, unmapped mm) rows."""
    by_pair: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for a, b, m, u in rows:
        by_pair.setdefault((a, b), []).append((m, u))
    pairs: dict[str, dict[str, dict]] = {}
    for (a, b), vals in by_pair.items():
        m, u = np.mean(vals, axis=0)
        pairs.setdefault(a, {})[b] = {"mapped_error_mm": round(float(m), 4),
                                      "unmapped_error_mm": round(float(u), 4),
                                      "ratio": round(float(m / u), 4), "n": len(vals)}
    allv = np.array([(m, u) for _, _, m, u in rows])
    m, u = allv.mean(axis=0)
    return {"mapped_error_mm": round(float(m), 4), "unmapped_error_mm": round(float(u), 4),
            "mapped_over_unmapped": round(float(m / u), 4),
            "max_pair_ratio": round(max(p["ratio"] for d in pairs.values() for p in d.values()), 4),
            "pairs": pairs, "rows": list(rows)}


def cross_validate(sets: Mapping[str, Mapping[str, Sequence[Track]]], *,
                   candidates: Sequence[Mapping], make: Callable[[Mapping], object],
                   n_folds: int | None = None) -> list[dict]:
    """Score candidate settings by cross-validation over training sentences.

    The sentences are split into ``n_folds`` folds (default: leave one sentence out); each
    candidate is fitted on the other folds and scored on the held fold by
    :func:`evaluate_maps`; the rows of every fold are pooled.

    Parameters
    ----------
    sets : dict sentence -> emotion -> list of Track
        Training sentences (each in every emotion).
    candidates : list of dict
        Settings; ``make(settings)`` returns an unfitted model.
    n_folds : int, optional
        Number of folds (sentences dealt round-robin in sorted order).

    Returns
    -------
    list of dict, one per candidate in order: ``settings``, ``mapped_error_mm``,
    ``mapped_over_unmapped``, ``max_pair_ratio``.
    """
    names = sorted(sets)
    k = len(names) if n_folds is None else max(2, min(int(n_folds), len(names)))
    if len(names) < 2:
        raise ValueError("cross-validation needs two or more training sentences")
    folds = [names[i::k] for i in range(k)]
    paths: dict = {}
    out = []
    for settings in candidates:
        rows = []
        for held in folds:
            fit_on = {s: sets[s] for s in names if s not in held}
            model = make(settings).fit(fit_on)
            rows += evaluate_maps(model, {s: sets[s] for s in held}, paths=paths)["rows"]
        res = summarize(rows)
        out.append({"settings": dict(settings), **{k_: res[k_] for k_ in
                    ("mapped_error_mm", "mapped_over_unmapped", "max_pair_ratio")}})
        log.info("cv %s: %s", settings, out[-1]["mapped_over_unmapped"])
    return out
