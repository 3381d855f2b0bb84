"""openSMILE functionals of the speech region: the real-speech classifier's features.

The ComParE 2016 functionals (Schuller et al., Interspeech 2016; 6373 values: statistics of 65
low-level descriptors and their deltas: loudness, band energies, MFCC, spectral shape, F0,
jitter, shimmer, HNR, ...) from audEERING's ``opensmile`` package (a PyPI wheel with the
openSMILE library inside; nothing is downloaded at run time), computed on the clip's **speech
region** only: from the first to the last 10 ms frame within 40 dB of the loudest (the region of
:func:`animepipe.emotion.classify.best_descriptors`). The region matters more than anything
else across corpora: RAVDESS clips carry a second of silence around the speech, natural speech
cut from a conversation none, so functionals over the whole clip (percentiles of loudness,
pause statistics) measured the framing rather than the voice. On the speech region the Urdu
cross-corpus UAR of a RAVDESS-trained model went from 0.26 to 0.48 (``bench classify``).

The same samples give the same values (``tests/emotion/test_smile.py``).
"""

from __future__ import annotations

import threading

import numpy as np

from animepipe.emotion.classify import _HOP, RATE, SpeechAnalysis, speech_analysis

#: Number of ComParE 2016 functionals.
N_COMPARE = 6373
#: Column of :func:`compare_features` holding the mean F0 of the voiced frames (Hz,
#: ``F0final_sma_posamean``): the pitch the classifier's pitch groups split speakers by.
COMPARE_PITCH = 3660
_FRAME = 400  # samples of one analysis frame (25 ms): the region ends with the last frame's span

_local = threading.local()


def _smile():
    """One ``opensmile.Smile`` per thread (building it parses the config: about 50 ms)."""
    if getattr(_local, "smile", None) is None:
        import opensmile

        _local.smile = opensmile.Smile(feature_set=opensmile.FeatureSet.ComParE_2016,
                                       feature_level=opensmile.FeatureLevel.Functionals)
    return _local.smile


def compare_names() -> list[str]:
    """The names of the :func:`compare_features` columns, in order (length :data:`N_COMPARE`)."""
    return list(_smile().feature_names)


def speech_region(x: np.ndarray, *, analysis: SpeechAnalysis | None = None) -> np.ndarray:
    """The samples from the first to the last frame within 40 dB of the loudest.

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples at 16 kHz.
    analysis : SpeechAnalysis, optional
        :func:`~animepipe.emotion.classify.speech_analysis` of ``x`` when the caller has it.

    Returns
    -------
    ndarray, shape (n_region,)
        A view of ``x``.
    """
    where = np.flatnonzero((speech_analysis(x) if analysis is None else analysis).active)
    return x[where[0] * _HOP: (where[-1] + 1) * _HOP + _FRAME]


def compare_features(x: np.ndarray, *, analysis: SpeechAnalysis | None = None) -> np.ndarray:
    """ComParE 2016 functionals of the speech region of one clip.

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples at 16 kHz (float, full scale 1).
    analysis : SpeechAnalysis, optional
        :func:`~animepipe.emotion.classify.speech_analysis` of ``x`` when the caller has it.

    Returns
    -------
    ndarray, shape (N_COMPARE,), float64
        Non-finite values (a functional of an empty descriptor) are 0.
    """
    seg = np.ascontiguousarray(speech_region(np.asarray(x, dtype=np.float64), analysis=analysis),
                               dtype=np.float32)
    out = _smile().process_signal(seg, RATE).to_numpy(dtype=np.float64)[0]
    if out.shape != (N_COMPARE,):
        raise RuntimeError(f"openSMILE gave {out.shape[0]} ComParE functionals, expected {N_COMPARE}")
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
