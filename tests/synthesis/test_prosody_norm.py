"""``synthesis.prosody_norm: utterance``: a clip's prosody moved onto the database's statistics."""

from __future__ import annotations

import numpy as np

from animepipe.synthesis.params import SynthesisParams
from animepipe.synthesis.synthesize import normalise_prosody


class _Graph:
    def __init__(self, curve):
        self._c = curve

    def curve(self, group):
        assert group == "prosody"
        return self._c


def test_clip_prosody_takes_the_database_mean_and_spread():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(500, 9)) * np.arange(1, 10) + 5.0
    clip = rng.normal(size=(80, 9)) * 30.0 - 40.0
    out = normalise_prosody(clip, _Graph(ref))
    assert out.shape == clip.shape
    assert np.allclose(out.mean(0), ref.mean(0)) and np.allclose(out.std(0), ref.std(0))
    # the shape over time is kept (per coefficient, an affine map)
    assert np.allclose([np.corrcoef(out[:, j], clip[:, j])[0, 1] for j in range(9)], 1.0)
    # a constant coefficient does not blow up; a one-frame clip is returned as it is
    clip[:, 3] = 2.0
    assert np.isfinite(normalise_prosody(clip, _Graph(ref))).all()
    assert np.array_equal(normalise_prosody(clip[:1], _Graph(ref)), clip[:1])


def test_setting_defaults_to_off():
    assert SynthesisParams().prosody_norm == "none"
