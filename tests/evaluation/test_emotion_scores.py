"""Emotion maps scored on recorded takes: the mean-shift baseline, evaluate_maps, cross-validation.

On the synthetic emotion corpus (:func:`synthetic.emotion_corpus`) the answer is known.
"""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import EMOTION_HELD as HELD
from synthetic import emotion_corpus

from animepipe.emotion.maps import EmotionMapper
from animepipe.evaluation.emotion_map import MeanShift, cross_validate, evaluate_maps
from animepipe.vocab import EMOTIONS


@pytest.fixture(scope="module")
def corpus_and_mapper():
    """The corpus, and maps fitted on its training sentences (as in ``tests/emotion``)."""
    corpus = emotion_corpus()
    return corpus, EmotionMapper(n_centres=120).fit({s: d for s, d in corpus.items() if s not in HELD})


def test_mean_shift_baseline_and_evaluate_maps(corpus_and_mapper):
    corpus, mapper = corpus_and_mapper
    train = {s: d for s, d in corpus.items() if s not in HELD}
    test = {s: corpus[s] for s in HELD}
    shift = MeanShift().fit(train)
    t = corpus["s5"]["sad"][0]
    out = shift.apply(t, source="sad", target="happy")
    idx = t.index(mapper.names_)
    want = np.mean([d["happy"][0].markers[:, idx].mean(axis=0) - d["sad"][0].markers[:, idx].mean(axis=0)
                    for d in train.values()], axis=0)
    np.testing.assert_allclose(out.markers[:, idx] - t.markers[:, idx],
                               np.broadcast_to(want, (t.n_frames, *want.shape)))
    paths: dict = {}
    res = evaluate_maps(mapper, test, paths=paths)
    assert len(paths) == 2 * 20 and len(res["rows"]) == 40
    assert {a: sorted(r) for a, r in res["pairs"].items()} == {a: sorted(set(EMOTIONS) - {a})
                                                                for a in EMOTIONS}
    assert all(p["n"] == 2 for r in res["pairs"].values() for p in r.values())
    base = evaluate_maps(shift, test, paths=paths)  # same paths: same unmapped error
    assert base["unmapped_error_mm"] == res["unmapped_error_mm"]
    # The synthetic emotions are pure offsets: the mean shift is nearly as good as the maps.
    assert base["mapped_over_unmapped"] < 0.3 and res["max_pair_ratio"] < 1.0


def test_cross_validation_ranks_settings_on_training_sentences(corpus_and_mapper):
    corpus, _ = corpus_and_mapper
    train = {s: d for s, d in corpus.items() if s not in HELD}
    cands = [{"linear": "none", "clip": False}, {"linear": "offset"}, {"model": "shift"}]

    def make(st):
        return MeanShift() if st.get("model") else EmotionMapper(n_centres=60, **st)

    rows = cross_validate(train, candidates=cands, make=make, n_folds=2)
    assert [r["settings"] for r in rows] == cands
    # Eq. 7 alone stays near the identity on sentences it never saw; the offset does not.
    assert rows[1]["mapped_error_mm"] < 0.5 * rows[0]["mapped_error_mm"]
    assert all(0 < r["mapped_over_unmapped"] < 1.5 for r in rows)
    with pytest.raises(ValueError, match="two or more"):
        cross_validate({"s0": corpus["s0"]}, candidates=cands, make=make)
