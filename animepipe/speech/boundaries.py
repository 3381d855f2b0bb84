"""Boundary refinement below the decoder's 10 ms frames, and pause checks on the audio.

Speech/pause boundaries move to the steepest level change within 30 ms (:func:`refine_pauses`):
the decoder's window smears both edges of every pause by about 13 ms. A gradual onset (a
nasal's murmur, a breathy vowel) is steepest in the middle of its rise, so from there the
boundary moves back to where the level leaves the pause's own level by ``pause_margin_db`` (and
an offset forward to where it comes back): the two-threshold endpoint rule of Rabiner & Sambur
(1975). A pause-to-stop boundary keeps the decoder's time (the stop's closure is as quiet as
the pause; the level rises at its burst).

The decoder's stop models absorb a pause that ends in a stop closure (a 150 ms silence becomes
one long "P"): :func:`hidden_pauses` finds quiet runs across word boundaries without a pause.
Vowel-nasal, nasal-stop and plosive-fricative boundaries move to their band-energy landmark
within 30 ms (:data:`LANDMARKS`, :func:`refine_landmarks`). :func:`speech_in_pauses` finds
voiced speech inside pauses (a transcript that lacks words).
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd

from animepipe.audio import Audio
from animepipe.speech.phones import word_intervals
from animepipe.vocab import SILENCE

#: Stops and affricates: their closure is silent, so their acoustic onset is the burst.
_STOPS = {"P", "B", "T", "D", "K", "G", "CH", "JH"}
_VOWELS = {"AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW", "OY", "UH", "UW"}
_NASALS = {"M", "N", "NG"}
_PLOSIVES = {"P", "B", "T", "D", "K", "G"}
_FRICATIVES = {"F", "V", "TH", "DH", "S", "Z", "SH", "ZH", "HH"}
#: Inner boundaries with an acoustic landmark (Stevens' abrupt band-energy changes): phones
#: before, phones after, band in Hz, and the level change that marks the boundary. Kept only
#: where it helped on simulated speech of other sentences than the benchmark's and did not hurt
#: the real references (animepipe/bench/align.py). Tried and left out: liquid-vowel and
#: vowel-liquid (worse on simulated speech, whose liquids end later than the real ones' labels),
#: vowel-stop and fricative-vowel (better on simulated speech, worse on the real references),
#: fricative-stop (no real reference boundary to check it on).
LANDMARKS = (
    (_VOWELS, _NASALS, (1000.0, 3000.0), "fall"),  # oral closure: F2-F3 energy drops
    (_NASALS, _STOPS, (0.0, 1000.0), "fall"),  # velum closes: the nasal murmur ends
    # the release: burst and frication start together; above 1 kHz, clear of the voice bar
    # of a voiced closure
    (_PLOSIVES, _FRICATIVES, (1000.0, 8000.0), "rise"),
)



def _level_db(x: np.ndarray, rate: int, *, win_s: float = 0.005, hop_s: float = 0.001):
    """Short-time level in dB (window ``win_s``, step ``hop_s``) and the window centres in s."""
    w, h = max(1, int(win_s * rate)), max(1, int(hop_s * rate))
    n = max(0, (x.shape[0] - w) // h + 1)
    c = np.concatenate([[0.0], np.cumsum(x.astype(np.float64) ** 2)])
    starts = np.arange(n) * h
    energy = (c[starts + w] - c[starts]) / w
    return 10.0 * np.log10(energy + 1e-12), (starts + w / 2) / rate


def refine_pauses(table: pd.DataFrame, audio: Audio, *, window: float = 0.05, lag: float = 0.005,
                  min_phone: float = 0.01, margin_db: float | None = None) -> pd.DataFrame:
    """Move each speech/pause boundary to the steepest level change near it.

    The level is taken in 5 ms windows every 1 ms; its change over ``lag`` either side is
    searched within ``window`` seconds of the boundary: the steepest rise for a
    pause-to-speech boundary, the steepest fall for speech-to-pause. With ``margin_db`` the
    boundary then moves back from the steepest rise (forward from the steepest fall), still
    within the window, to the last point whose level is more than ``margin_db`` above the
    pause's median level: a gradual onset or decay starts (ends) there, not at its steepest
    point (the endpoint rule of Rabiner & Sambur 1975 with the pause as the noise reference).
    Scale-free, so it works on quiet and noisy recordings alike; no segment gets shorter than
    ``min_phone``.
    A pause-to-stop boundary stays where the decoder put it: a stop starts with its silent
    closure, and the level rises only at its burst.

    Parameters
    ----------
    table : DataFrame
        A phoneme table (contiguous).
    audio : Audio
        The utterance's audio.
    margin_db : float, optional
        Level above the pause's median (dB) that marks the edge of a rise or decay; None:
        the boundary stays at the steepest change.

    Returns
    -------
    DataFrame
        A copy with moved ``start``/``end`` times (same rows; ``attrs`` kept, words moved).
    """
    a = audio.mono()
    level, t = _level_db(a.samples, a.rate)
    k = max(1, int(round(lag / 0.001)))
    if level.size <= 2 * k:
        return table
    slope = np.zeros_like(level)
    slope[k:-k] = level[2 * k:] - level[:-2 * k]
    st = table["start"].to_numpy().copy()
    en = table["end"].to_numpy()
    ph = table["phone"].to_numpy()
    for i in range(1, len(st)):
        onset = ph[i - 1] == SILENCE and ph[i] != SILENCE and ph[i] not in _STOPS
        offset = ph[i - 1] != SILENCE and ph[i] == SILENCE
        if not (onset or offset):
            continue
        lo, hi = st[i - 1] + min_phone, en[i] - min_phone
        idx = np.flatnonzero((t > max(st[i] - window, lo)) & (t < min(st[i] + window, hi)))
        if idx.size < 3:
            continue
        j = idx[np.argmax(slope[idx])] if onset else idx[np.argmin(slope[idx])]
        if margin_db is not None:
            # from the steepest change to the edge of the rise (decay): where the level comes
            # within margin_db of the pause's own (median) level
            p0, p1 = (st[i - 1], en[i - 1]) if onset else (st[i], en[i])
            pause = level[(t >= p0) & (t < p1)]
            if pause.size:
                quiet, step = float(np.median(pause)) + float(margin_db), -1 if onset else 1
                while idx[0] < j + step < idx[-1] and level[j + step] > quiet:
                    j += step
        st[i] = round(float(min(max(t[j], lo), hi)), 6)
    return _moved(table, st)


def refine_landmarks(table: pd.DataFrame, audio: Audio, *, window: float = 0.03, lag: float = 0.005,
                     min_phone: float = 0.01, landmarks=LANDMARKS) -> pd.DataFrame:
    """Move inner boundaries of the classes in ``landmarks`` to their band-energy landmark.

    For each rule (phones before, phones after, band, "rise" or "fall") the band's level is
    taken in 10 ms windows every 1 ms (4th-order Butterworth, zero phase) and a matching
    boundary moves to its steepest rise or fall (change over ``lag`` either side) within
    ``window`` seconds; no segment gets shorter than ``min_phone``.

    Returns
    -------
    DataFrame
        A copy with moved times (same rows; ``attrs`` kept, words moved with their phones).
    """
    from animepipe.filters import sosfiltfilt  # scipy's, bit for bit, without importing scipy.signal

    a = audio.mono()
    x = a.samples.astype(np.float64)
    st = table["start"].to_numpy().copy()
    en = table["end"].to_numpy()
    ph = table["phone"].to_numpy()
    k = max(1, int(round(lag / 0.001)))
    for before, after, (lo, hi), change in landmarks:
        hits = [i for i in range(1, len(st)) if ph[i - 1] in before and ph[i] in after]
        if not hits:
            continue
        sos, zi = _band_filter(float(lo), float(hi), int(a.rate))
        for i in hits:
            # filter only the stretch around the boundary (50 ms of context beyond the window)
            c0 = max(0, int((st[i] - window - 0.05) * a.rate))
            c1 = min(x.shape[0], int((st[i] + window + 0.05) * a.rate))
            if c1 - c0 < int(0.05 * a.rate):
                continue
            level, t = _level_db(sosfiltfilt(sos, zi, x[c0:c1]), a.rate, win_s=0.01, hop_s=0.001)
            t = t + c0 / a.rate
            slope = np.zeros_like(level)
            slope[k:-k] = level[2 * k:] - level[:-2 * k]
            lo_t, hi_t = st[i - 1] + min_phone, en[i] - min_phone
            idx = np.flatnonzero((t > max(st[i] - window, lo_t)) & (t < min(st[i] + window, hi_t)))
            if idx.size < 3:
                continue
            j = idx[np.argmax(slope[idx])] if change == "rise" else idx[np.argmin(slope[idx])]
            st[i] = round(float(t[j]), 6)
    return _moved(table, st)


@functools.lru_cache(maxsize=16)
def _band_filter(lo: float, hi: float, rate: int) -> tuple[np.ndarray, np.ndarray]:
    """4th-order Butterworth band (low-pass when ``lo <= 0``) as second-order sections and their
    ``sosfilt_zi`` (``butter(..., fs=rate)``'s coefficients, cached: :func:`animepipe.filters.butter_sos`)."""
    from animepipe.filters import butter_sos

    hi = min(hi, 0.49 * rate)
    if lo <= 0:
        return butter_sos(4, 2 * hi / rate, btype="lowpass")
    return butter_sos(4, 2 * np.array([lo, hi]) / rate, btype="bandpass")


def _moved(table: pd.DataFrame, st: np.ndarray) -> pd.DataFrame:
    """``table`` with new phone starts ``st`` (ends follow); word edges move with their phones."""
    en = table["end"].to_numpy()
    out = table.copy()
    out["start"] = st
    out["end"] = np.r_[st[1:], en[-1]]
    out.attrs = dict(table.attrs)
    if out.attrs.get("words"):
        moved = dict(zip(table["start"].to_numpy()[1:], st[1:]))
        moved_end = dict(zip(en[:-1], st[1:]))
        out.attrs["words"] = [(moved.get(a0, a0), moved_end.get(b0, b0), w)
                              for a0, b0, w in out.attrs["words"]]
    return out


def hidden_pauses(audio: Audio, table: pd.DataFrame, *, min_pause: float, tolerance: float = 0.02,
                  margin_db: float = 10.0) -> set[int]:
    """Word boundaries without a pause in ``table`` that lie in a long quiet run of the audio.

    Quiet: the level (10 ms windows every 5 ms) within ``margin_db`` of the recording's noise
    floor (its 5th percentile). A run at least ``min_pause`` seconds long that contains (within
    ``tolerance`` s) the end of word k where word k+1 follows without a pause gives k. Each
    stop centred in the run explains ``min_pause`` of it as closure (a cluster such as the
    "pt" of "ripped" is quiet for longer than one closure without being a pause).

    Returns
    -------
    set of int
        Indices k into the table's words (``attrs["words"]``); empty when ``min_pause <= 0``.
    """
    words = word_intervals(table)
    if min_pause <= 0 or len(words) < 2:
        return set()
    a = audio.mono()
    level, t = _level_db(a.samples, a.rate, win_s=0.01, hop_s=0.005)
    if level.size < 3:
        return set()
    quiet = np.r_[False, level < np.percentile(level, 5) + margin_db, False]
    edges = np.flatnonzero(np.diff(quiet.astype(np.int8)))
    runs = [(t[i0] - 0.005, t[i1 - 1] + 0.005) for i0, i1 in zip(edges[::2], edges[1::2])]
    ph, mid = table["phone"].to_numpy(), 0.5 * (table["start"].to_numpy() + table["end"].to_numpy())
    stops = mid[np.isin(ph, list(_STOPS))]
    runs = [(r0, r1) for r0, r1 in runs
            if r1 - r0 >= min_pause * max(1, int(np.count_nonzero((stops >= r0) & (stops <= r1))))]
    out = set()
    for k, ((_a0, b0, _w0), (a1, _b1, _w1)) in enumerate(zip(words[:-1], words[1:])):
        if a1 - b0 > 1e-9:
            continue  # a pause is there already
        if any(r0 - tolerance <= b0 <= r1 + tolerance for r0, r1 in runs):
            out.add(k)
    return out


def speech_in_pauses(audio: Audio, table: pd.DataFrame, *, hop_s: float = 0.01,
                     min_pause: float = 0.0) -> list[tuple]:
    """Pauses of a phoneme table that contain voiced, speech-level sound, longest run first.

    A frame (40 ms window, 10 ms apart) counts as speech when it is voiced (normalised
    autocorrelation peak above 0.6 at a lag of 2.5-16 ms, 60-400 Hz) and its level is above
    halfway between the noise floor (10th percentile) and the median level of the phones.
    Breath and noise in real pauses are unvoiced, so they do not count. Pauses shorter
    than ``min_pause`` seconds are skipped.

    Returns
    -------
    list of (start s, end s, speech inside s)
    """
    a = audio.mono().resample(16000)
    x = a.samples.astype(np.float64)
    hop, win = int(round(hop_s * a.rate)), int(0.04 * a.rate)
    if x.shape[0] < win:
        return []
    n = (x.shape[0] - win) // hop + 1
    t = (np.arange(n) * hop + win / 2) / a.rate  # window centres
    pauses = [(float(r.start), float(r.end)) for r in table.itertuples(index=False)
              if r.phone == SILENCE and r.end - r.start >= min_pause]
    if not pauses or (table["phone"] == SILENCE).all():
        return []
    starts = np.arange(n) * hop
    c = np.concatenate([[0.0], np.cumsum(x**2)])
    s1 = np.concatenate([[0.0], np.cumsum(x)])
    power = (c[starts + win] - c[starts]) / win - ((s1[starts + win] - s1[starts]) / win) ** 2
    level = 10.0 * np.log10(np.maximum(power, 0.0) + 1e-12)
    phone = np.zeros(n, bool)
    for r in table.itertuples(index=False):
        if r.phone != SILENCE:
            phone |= (t >= r.start) & (t < r.end)
    floor = np.percentile(level, 10)
    loud = level > floor + 0.5 * (np.median(level[phone]) - floor) if phone.any() else np.zeros(n, bool)
    lo, hi = int(a.rate / 400), int(a.rate / 60)
    out = []
    for p0, p1 in pauses:
        idx = np.flatnonzero((t >= p0) & (t < p1) & loud)  # only loud frames need the voicing test
        if idx.size == 0:
            continue
        frames = x[starts[idx, None] + np.arange(win)[None, :]]
        frames = frames - frames.mean(axis=1, keepdims=True)
        ac = np.fft.irfft(np.abs(np.fft.rfft(frames * np.hanning(win), 2 * win)) ** 2)[:, :win]
        voiced = ac[:, lo:hi].max(axis=1) / np.maximum(ac[:, 0], 1e-12) > 0.6
        total = int(np.count_nonzero(voiced))
        if total:
            out.append((p0, p1, total * hop_s))
    return sorted(out, key=lambda o: -o[2])
