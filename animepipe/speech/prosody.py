"""Prosody features: RASTA-PLP cepstral trajectories at the motion frame rate (paper section 4.1).

Each phoneme's prosody curve C is cut out of these trajectories with the phoneme table's
start/end times. The analysis follows Hermansky & Morgan (1994) as implemented in Dan Ellis's
``rastaplp.m``: power spectrum, Bark filter bank, RASTA band-pass filtering of the log
critical-band trajectories, equal-loudness weighting, cube-root compression, all-pole model
(order 12), cepstra (c0 = log gain, c1, ...), cepstral lifter.

The Bark filter bank, framing, Hann window and RASTA filter are spafe 0.3.3's
(``bark_filter_banks``, ``framing``, ``windowing``, ``rasta_filter``) written here in NumPy with
the same arithmetic, so the features are bit-identical to spafe's (a test compares them) while
the analysis costs only its filtering: importing spafe imports ``scipy.signal`` (seconds at
start-up, more than the analysis of a minute of speech), and its filter bank is a Python loop
(kept, but built once per setting). spafe's own ``rplp`` is not used: in spafe 0.3.3 it filters
across bands instead of over time, applies the equal-loudness curve to spectral *values*
instead of band frequencies, and its LPC-to-cepstrum recursion multiplies by the wrong term,
which leaves c1..c12 almost constant (std ~0.003).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, fields

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.params import Params, section


@section("prosody")
@dataclass(frozen=True)
class ProsodyParams(Params):
    """RASTA-PLP settings (config section ``prosody``; ``data_schemas/config.schema.yaml``)."""

    n_coeffs: int = 9  #: the paper: the first nine RASTA-PLP parameters
    model_order: int = 12  #: all-pole model order (rastaplp.m default)
    n_filters: int = 21  #: Bark bands over 0-8 kHz (1 + ceil(bark(8000)))
    win_s: float = 0.025
    hop_s: float = 0.010
    nfft: int = 512
    rasta: bool = True
    lifter: float = 0.6  #: cepstral lifter exponent (rastaplp.m)
    sample_rate: int = 16000  #: analysis rate; other audio is resampled first


_FIELDS = {f.name for f in fields(ProsodyParams)}


def prosody_params(config: dict | ProsodyParams | None) -> ProsodyParams:
    """The ``prosody`` settings of a whole config, of its section, or given as they are."""
    if isinstance(config, dict) and "prosody" not in config and not set(config) <= _FIELDS:
        return ProsodyParams.from_config(config, whole=True)  # a whole config without the section
    return ProsodyParams.from_config(config)


def _bark_to_hz(bark: np.ndarray) -> np.ndarray:
    # inverse of spafe's "Wang" conversion: bark = 6 asinh(f / 600)
    return 600.0 * np.sinh(np.asarray(bark) / 6.0)


def _hz_to_bark(f):
    # spafe's "Wang" conversion
    return 6 * np.arcsinh(f / 600)


@functools.lru_cache(maxsize=8)
def bark_filter_bank(*, n_filters: int, nfft: int, rate: int) -> tuple[np.ndarray, np.ndarray]:
    """spafe 0.3.3's ``bark_filter_banks`` (constant scale, Wang conversion, 0 to rate / 2 Hz).

    Returns
    -------
    fbank : ndarray, shape (n_filters, nfft // 2 + 1)
        One filter per row over the FFT bins (read-only: shared between calls).
    centres : ndarray, shape (n_filters,)
        Band centres in Bark.
    """
    centres = np.linspace(_hz_to_bark(0), _hz_to_bark(rate / 2), n_filters)
    bins = np.floor(np.array([(nfft + 1) * (_bark_to_hz(c) / rate) for c in centres]))
    fbank = np.zeros([n_filters, nfft // 2 + 1])
    for j in range(n_filters):
        fc = centres[j]
        for i in range(int(bins[0]), int(bins[n_filters - 1])):
            d = _hz_to_bark((i * rate) / (nfft + 1)) - fc
            if d < -1.3 or d > 2.5:
                v = 0
            elif -1.3 <= d <= -0.5:
                v = 10 ** (2.5 * (d + 0.5))
            elif -0.5 < d < 0.5:
                v = 1
            else:
                v = 10 ** (-1 * (d - 0.5))
            fbank[j, i] = v
    fbank = fbank * np.ones((n_filters, 1))
    fbank.flags.writeable = False
    centres.flags.writeable = False
    return fbank, centres


#: the RASTA band-pass (rastaplp.m, spafe's ``rasta_filter``): FIR numerator, one pole at 0.94
_RASTA_B = (-1 * np.arange(-2, 3)) / np.sum(np.arange(-2, 3) ** 2)
_RASTA_POLE = 0.94


def rasta_filter(x: np.ndarray) -> np.ndarray:
    """spafe's ``rasta_filter``: each row of ``x`` filtered along its length.

    The same arithmetic as ``scipy.signal.lfilter``'s transposed direct form II (so the result is
    bit-identical), run on all rows at once: the first four outputs are zero (they only set the
    filter's state), then the band-pass. Of the filter's four state registers only the first
    feeds back (one pole), so the other three are sums of the input known beforehand, and the
    loop over time is two operations on a column.

    Parameters
    ----------
    x : ndarray, shape (n_rows, n_steps)
        E.g. (bands, frames) log critical-band energies.

    Returns
    -------
    ndarray, shape (n_rows, n_steps)
    """
    x = np.asarray(x, dtype=np.float64)
    b, a1 = _RASTA_B, -_RASTA_POLE
    y = np.zeros(x.shape)
    if x.shape[1] <= 4:
        return y
    # lfilter's FIR path (np.convolve) on the first four values: its outputs are dropped and the
    # state it leaves is the convolution's tail (the steady-state start only moves those outputs)
    tail = np.array([np.convolve(b, row[:4])[4:] for row in x])  # (n_rows, 4): registers z0..z3
    xs = x[:, 4:]

    def prev(first, later):  # a register's value one step before: its start, then its past
        return np.concatenate([first[:, None], later[:, :-1]], axis=1)

    z3 = xs * b[4]  # the zero denominator terms subtract an exact zero: left out
    z2 = prev(tail[:, 3], z3) + xs * b[3]
    z1 = prev(tail[:, 2], z2) + xs * b[2]
    w = np.ascontiguousarray((prev(tail[:, 1], z1) + xs * b[1]).T)  # z1[n-1] + b1 x[n]
    bx = np.ascontiguousarray((b[0] * xs).T)
    out = np.empty_like(bx)
    z0 = tail[:, 0]
    for n in range(bx.shape[0]):
        yn = z0 + bx[n]
        z0 = w[n] - yn * a1
        out[n] = yn
    y[:, 4:] = out.T
    return y


def rasta_plp(samples: np.ndarray, *, rate: int, n_ceps: int = 13, model_order: int = 12,
              n_filters: int = 21, win_s: float = 0.025, hop_s: float = 0.010, nfft: int = 512,
              rasta: bool = True, lifter: float = 0.6) -> tuple[np.ndarray, float]:
    """RASTA-PLP cepstra of a mono signal, one row per analysis frame.

    Parameters
    ----------
    samples : ndarray, shape (n_samples,)
        Mono float samples.
    rate : int
        Sampling rate in Hz.
    n_ceps : int
        Number of cepstral coefficients returned (c0 .. c{n_ceps-1}).

    Returns
    -------
    cepstra : ndarray, shape (n_frames, n_ceps)
        Frame ``i`` is centred at ``i * hop`` seconds (the signal is padded by half a window).
    hop : float
        Frame step in seconds.
    """
    x = np.asarray(samples, dtype=np.float64)
    win = int(round(win_s * rate))
    hop = int(round(hop_s * rate))
    # Deterministic -100 dB noise floor: exact digital silence would put log(0) into RASTA.
    x = x + 1e-5 * np.random.default_rng(0).standard_normal(x.shape[0])
    half = win // 2
    x = np.pad(x, (half, win - half), mode="reflect" if x.shape[0] > win else "constant")
    # spafe's framing: lengths through seconds and back, truncated
    flen, fstep = int((win / rate) * rate), int((hop / rate) * rate)
    frames = np.lib.stride_tricks.as_strided(x, shape=((x.size - flen) // fstep + 1, flen),
                                             strides=(fstep * x.strides[0], x.strides[0]))
    spec = np.abs(np.fft.rfft(np.hanning(flen) * frames, nfft)) ** 2

    fbank, centres_bark = bark_filter_bank(n_filters=n_filters, nfft=nfft, rate=int(rate))
    aud = spec @ fbank.T  # (n_frames, n_filters)
    aud = np.maximum(aud, 1e-12)
    if rasta:
        # the filter runs along each row: pass (bands, frames) so it filters over time.
        aud = np.exp(rasta_filter(np.log(aud).T).T)

    # Equal-loudness pre-emphasis at the band centres, intensity-loudness power law.
    fsq = _bark_to_hz(centres_bark) ** 2
    eql = (fsq / (fsq + 1.6e5)) ** 2 * (fsq + 1.44e6) / (fsq + 9.61e6)
    post = (aud * eql) ** 0.33
    post[:, 0] = post[:, 1]  # edge bands are unreliable (rastaplp.m copies the neighbours)
    post[:, -1] = post[:, -2]

    # All-pole model from the autocorrelation (inverse DFT of the symmetric power spectrum).
    full = np.concatenate([post, post[:, -2:0:-1]], axis=1)
    r = np.real(np.fft.ifft(full, axis=1))[:, : model_order + 1]
    a, err = _levinson(r, model_order)
    ceps = _lpc_to_cepstrum(a / err[:, None], n_ceps)
    if lifter:
        ceps = ceps * np.concatenate([[1.0], np.arange(1, n_ceps) ** float(lifter)])
    return ceps, hop / rate


def _levinson(r: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Levinson-Durbin on many frames at once.

    Parameters
    ----------
    r : ndarray, shape (n_frames, >= order + 1)
        Autocorrelation lags 0..order per frame.

    Returns
    -------
    a : ndarray, shape (n_frames, order + 1)
        Predictor polynomial, ``a[:, 0] == 1``.
    err : ndarray, shape (n_frames,)
        Prediction error power (floored to stay positive).
    """
    n = r.shape[0]
    a = np.zeros((n, order + 1))
    a[:, 0] = 1.0
    err = np.maximum(r[:, 0].copy(), 1e-12)
    for i in range(1, order + 1):
        acc = r[:, i] + np.einsum("fj,fj->f", a[:, 1:i], r[:, i - 1:0:-1]) if i > 1 else r[:, 1].copy()
        k = -acc / err
        prev = a[:, 1:i].copy()
        a[:, 1:i] = prev + k[:, None] * prev[:, ::-1]
        a[:, i] = k
        err = np.maximum(err * (1.0 - k * k), 1e-12)
    return a, err


def _lpc_to_cepstrum(a: np.ndarray, n_ceps: int) -> np.ndarray:
    """Cepstra of all-pole models ``1 / A(z)`` (lpc2cep.m), ``a`` (n_frames, p + 1) gain-normalised."""
    c = np.zeros((a.shape[0], n_ceps))
    c[:, 0] = -np.log(a[:, 0])
    a = a / a[:, :1]
    p = a.shape[1] - 1
    for n in range(1, n_ceps):
        acc = np.zeros(a.shape[0])
        for m in range(1, min(n, p + 1)):
            acc += (n - m) * a[:, m] * c[:, n - m]
        c[:, n] = -((a[:, n] if n <= p else 0.0) + acc / n)
    return c


def prosody_features(audio: Audio, *, frame_rate: float = 120.0, n_frames: int | None = None,
                     n_coeffs: int | None = None, config: dict | ProsodyParams | None = None
                     ) -> np.ndarray:
    """RASTA-PLP trajectories sampled at the motion frame rate.

    Parameters
    ----------
    audio : Audio
        Speech; stereo is averaged, other rates are resampled to the analysis rate (16 kHz).
    frame_rate : float
        Output rate in Hz (the motion capture rate, 120 Hz by default).
    n_frames : int, optional
        Number of output frames; default ``int(round(duration * frame_rate))``.
    n_coeffs : int, optional
        Number of coefficients kept (c0 .. c{n_coeffs-1}); default the ``n_coeffs`` setting
        (the paper keeps nine).
    config : dict, optional
        The workflow config (its ``prosody`` section) or that section itself.

    Returns
    -------
    ndarray, shape (n_frames, n_coeffs), float64
        Row ``i`` is the linearly interpolated RASTA-PLP vector at ``i / frame_rate`` seconds;
        deterministic for the same audio.
    """
    s = prosody_params(config)
    n_coeffs = int(s.n_coeffs if n_coeffs is None else n_coeffs)
    a = audio.mono().resample(int(s.sample_rate))
    if a.samples.shape[0] == 0:
        raise InputError(None, "cannot compute prosody of empty audio")
    if n_frames is None:
        n_frames = int(round(audio.duration * frame_rate))
    n_ceps = max(int(n_coeffs), 2)
    ceps, hop = rasta_plp(a.samples, rate=a.rate, n_ceps=n_ceps, model_order=int(s.model_order),
                          n_filters=int(s.n_filters), win_s=float(s.win_s), hop_s=float(s.hop_s),
                          nfft=int(s.nfft), rasta=bool(s.rasta), lifter=float(s.lifter))
    ceps = ceps[:, :n_coeffs]
    t_in = np.arange(ceps.shape[0]) * hop
    t_out = np.arange(int(n_frames)) / float(frame_rate)
    out = np.empty((int(n_frames), n_coeffs))
    for k in range(n_coeffs):
        out[:, k] = np.interp(t_out, t_in, ceps[:, k])
    return out


def phone_curves(features: np.ndarray, rate: float, table) -> list[np.ndarray]:
    """Each phoneme's prosody curve C: the frames whose times fall inside the phone.

    Parameters
    ----------
    features : ndarray, shape (n_frames, n_coeffs)
        Trajectories from :func:`prosody_features` (frame ``i`` at ``i / rate`` s).
    rate : float
        Their frame rate in Hz.
    table : DataFrame
        A phoneme table (``start``/``end`` in seconds).

    Returns
    -------
    list of ndarray, each (n_i, n_coeffs)
        Frames ``i`` with ``start <= i / rate < end``; a phone shorter than a frame step gets
        the frame nearest its middle, so no curve is empty.
    """
    feats = np.asarray(features)
    n = feats.shape[0]
    out = []
    for start, end in zip(table["start"].to_numpy(), table["end"].to_numpy()):
        i0, i1 = int(np.ceil(start * rate - 1e-9)), int(np.ceil(end * rate - 1e-9))
        i0, i1 = min(max(i0, 0), n), min(max(i1, 0), n)
        if i1 <= i0:
            mid = min(max(int(round(0.5 * (start + end) * rate)), 0), n - 1)
            i0, i1 = mid, mid + 1
        out.append(feats[i0:i1])
    return out


def save_prosody(path: str | os.PathLike, features: np.ndarray, rate: float, *,
                 attrs: dict | None = None) -> None:
    """Write prosody trajectories to HDF5 atomically.

    Parameters
    ----------
    features : ndarray, shape (n_frames, n_coeffs)
    rate : float
        Frame rate in Hz (frame ``i`` at ``i / rate`` seconds).
    """
    import h5py

    feats = np.asarray(features, dtype=np.float64)
    if feats.ndim != 2:
        raise ValueError(f"prosody features must be 2-D, got shape {feats.shape}")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            d = f.create_dataset("features", data=feats)
            d.attrs["rate"] = float(rate)
            d.attrs["method"] = "rasta-plp"
            d.attrs["columns"] = ",".join(f"c{i}" for i in range(feats.shape[1]))
            for k, v in (attrs or {}).items():
                f.attrs[k] = v


def load_prosody(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Read prosody written by :func:`save_prosody`: ``(features (n_frames, n_coeffs), rate Hz)``."""
    import h5py

    try:
        with h5py.File(os.fspath(path), "r") as f:
            d = f["features"]
            return np.asarray(d[()], dtype=np.float64), float(d.attrs["rate"])
    except (OSError, KeyError) as exc:
        raise InputError(path, f"not a prosody file: {exc}") from None
