"""animepipe.filters: scipy's Butterworth zero-phase filtering bit for bit, without scipy.signal."""

from __future__ import annotations

import numpy as np
import pytest


def test_sosfiltfilt_and_butter_are_scipys_bit_for_bit(tmp_path, monkeypatch):
    from scipy.signal import butter
    from scipy.signal import sosfiltfilt as scipy_sosfiltfilt

    import animepipe.cache
    from animepipe.filters import butter_sos, sosfiltfilt

    monkeypatch.setenv("ANIMEPIPE_CACHE", str(tmp_path))
    rng = np.random.default_rng(5)
    cases = [(4, 0.1, "low", 500, 21), (2, 0.031, "low", 40, 9), (4, 0.5, "low", 5, 4),
             (3, 0.2, "low", 1200, 21),
             (4, [2 * 300 / 16000, 2 * 3000 / 16000], "bandpass", 1600, None),
             (4, 2 * 7840 / 16000, "lowpass", 900, None)]
    for order, wn, btype, n, pad in cases:
        x = rng.standard_normal(n).cumsum()
        sos = butter(order, wn, btype=btype, output="sos")
        for _ in range(2):  # computed, then read back from the cache on disk
            animepipe.cache._MEMORY.clear()
            got_sos, zi = butter_sos(order, wn, btype=btype)
            np.testing.assert_array_equal(got_sos, sos)
            np.testing.assert_array_equal(sosfiltfilt(got_sos, zi, x, padlen=pad),
                                          scipy_sosfiltfilt(sos, x, padlen=pad))
    assert len(list(tmp_path.glob("butter-sos-*.json"))) == len(cases)
    # butter(..., fs=fs) is butter(2 f / fs)
    np.testing.assert_array_equal(butter(4, [300.0, 3000.0], btype="bandpass", fs=16000, output="sos"),
                                  butter_sos(4, 2 * np.array([300.0, 3000.0]) / 16000, btype="bandpass")[0])
    with pytest.raises(ValueError, match="padlen"):
        sosfiltfilt(*butter_sos(4, 0.1), np.zeros(15))  # scipy: longer than 3 (2 n_sections + 1)
