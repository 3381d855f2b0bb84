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

#: openSMILE's config files (package data of the ``opensmile`` wheel), relative to its config root.
_CONFIG = "compare/ComParE_2016.conf"
_OPTIONS = {"source": "shared/standard_external_wave_input.conf.inc",
            "sink": "shared/standard_external_data_output_single.conf.inc",
            "bufferModeRbConf": "shared/BufferModeRb.conf.inc",
            "frameModeFunctionalsConf": "shared/FrameModeFunctionals.conf.inc"}


def _smile_lib():
    """openSMILE's ctypes binding (``opensmile/core/lib.py``), loaded without the package's ``__init__``.

    ``import opensmile`` costs about a second (pandas, audinterface, audobject) for the
    front end this module does not use; ``lib.py`` itself needs only ctypes and numpy. The
    values are those of ``opensmile.Smile(ComParE_2016, Functionals).process_signal``
    (``tests/emotion/test_smile.py`` compares them).
    """
    mod = getattr(_local, "lib", None)
    if mod is None:
        import importlib.util
        import sys
        from pathlib import Path

        spec = importlib.util.find_spec("opensmile")
        if spec is None or not spec.submodule_search_locations:
            raise RuntimeError("the opensmile package is not installed (pip install opensmile)")
        root = Path(next(iter(spec.submodule_search_locations))) / "core"
        name = "animepipe._opensmile_lib"
        mod = sys.modules.get(name)
        if mod is None:
            lib_spec = importlib.util.spec_from_file_location(name, root / "lib.py")
            mod = importlib.util.module_from_spec(lib_spec)
            lib_spec.loader.exec_module(mod)
            sys.modules[name] = mod
        mod.CONFIG_ROOT = root / "config"
        _local.lib = mod
    return mod


def _open_smile(**extra):
    """A new openSMILE instance with the ComParE 2016 functionals config (caller frees it)."""
    lib = _smile_lib()
    root = lib.CONFIG_ROOT
    options = {k: str(root / v) for k, v in _OPTIONS.items()} | {"sinkLevel": "func", **extra}
    smile = lib.OpenSMILE()
    smile.initialize(config_file=str(root / _CONFIG), options=options, loglevel=2)
    return smile


def _run_smile(seg: np.ndarray) -> list[np.ndarray]:
    """Run the ComParE 2016 functionals config on 16-bit samples; the sink's frames (each (N,))."""
    # opensmile.Smile's conversion: scale by 32768, then truncate to int16.
    pcm = (seg.astype(np.float32) * np.float32(32768)).astype(np.int16)
    frames: list[np.ndarray] = []
    smile = _open_smile(sampleRate=RATE, nBits=16)
    try:
        smile.external_sink_set_callback_ex("extsink", lambda data, meta: frames.append(data.copy()))
        smile.external_audio_source_write_data("extsource", bytes(pcm))
        smile.external_audio_source_set_eoi("extsource")
        smile.run()
    finally:
        smile.free()
    return frames


def compare_names() -> list[str]:
    """The names of the :func:`compare_features` columns, in order (length :data:`N_COMPARE`)."""
    smile = _open_smile()
    try:
        n = smile.external_sink_get_num_elements("extsink")
        return [smile.external_sink_get_element_name("extsink", i) for i in range(n)]
    finally:
        smile.free()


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
    frames = _run_smile(seg)
    if not frames:  # opensmile.Smile fills a too-short segment with NaN the same way
        frames = [np.full(N_COMPARE, np.nan)]
    out = np.vstack(frames)[0].astype(np.float64)
    if out.shape != (N_COMPARE,):
        raise RuntimeError(f"openSMILE gave {out.shape[0]} ComParE functionals, expected {N_COMPARE}")
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
