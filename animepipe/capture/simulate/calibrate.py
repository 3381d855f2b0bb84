"""Calibration of the simulator's articulation on tracked real faces (issue 23).

The hand-set articulation (:mod:`animepipe.capture.simulate.articulation`) gives every viseme a
jaw target and Cohen-Massaro dominance by hand. Here the same model is fitted to the mouth
opening of real talking-face clips (MediaPipe landmarks, phones from forced alignment of the
transcript where there is one, else recognized):

``O(t) = sum_i w_i(t) T_{p_i} / sum_i w_i(t)``, ``w_i(t) = alpha_{v_i} exp(-rate_i |t - c_i|)``,
``c_i`` the phone's centre minus ``lead`` (s; positive: the gesture leads the sound),
``rate_i = theta_scale * clip(1.6 / duration_i, 10, 40)`` after the centre and
``anticipation * rate_i`` before it (smaller: the gesture starts earlier). Each clip's
tracked opening is ``y_c(t) = a_c O(t) + b_c``: ``a_c`` the clip's articulation amplitude
(geometric mean 1 over clips), ``b_c`` its closed-mouth level.

Units (the simulated markers'): the tracked opening is MediaPipe's inner-lip gap (landmarks
13-14) over the mouth width (61-291), times the simulated face's rest mouth width
(``LIP_CORNER_L`` - ``LIP_CORNER_R``, :data:`SIM_MOUTH_WIDTH_MM`, 53 mm): a real mouth as wide as
the simulated one. Targets are mm of inner-lip opening above that of the bilabials (pinned to
0: the per-clip level ``b_c`` leaves the common offset free). The simulator turns an opening into
a jaw angle through the simulated face's own opening per degree
(:func:`~animepipe.capture.simulate.articulation.jaw_matching`; the model's curves themselves
live in :mod:`~animepipe.capture.simulate.articulation`, this module fits them).

Per-phone targets are shrunk to their viseme's (ridge, ``shrink`` frames' worth); viseme
targets and per-phone offsets are solved by least squares; ``lead``, ``theta_scale``,
``anticipation`` by grid search and the per-viseme dominance ``alpha`` by coordinate descent
over a grid, all on the mean per-clip Pearson r of model and track (what ``bench lipsync``
scores). The spread of people's articulation: per speaker the geometric mean of its clips'
``a_c`` (amplitude), phones per second of speech (rate), and the left-right asymmetry of the
inner-lip gap (landmarks 81-178 on the side of landmark 61, 311-402 on the side of 291:
``(g291 - g61) / (g291 + g61)``, median over frames with the mouth open).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from animepipe.capture.simulate.articulation import (
    SIM_MOUTH_WIDTH_MM,
    dominance,
)
from animepipe.vocab import PHONE_TO_VISEME, PHONES, SILENCE, VISEMES, normalize_phone

log = logging.getLogger(__name__)

VISEME_NAMES = tuple(VISEMES)
#: the viseme whose opening target is pinned to 0 mm (lips closed)
ANCHOR = "bilabial"
LEADS = (-0.04, -0.02, 0.0, 0.02, 0.04, 0.06, 0.08, 0.10)
THETA_SCALES = (0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8)
ANTICIPATIONS = (0.25, 0.4, 0.6, 0.8, 1.0, 1.3)
ALPHAS = (0.15, 0.3, 0.6, 1.0, 1.6, 2.5, 4.0, 6.0, 10.0)
SWEEPS = 2
#: ridge weight of a phone's offset from its viseme's target, in frames
SHRINK = 200.0
ALT_ITERS = 4
#: frames with the opening above this share of the clip's range count as "open" (asymmetry)
OPEN_SHARE = 0.4
TABLE = Path(__file__).with_name("data") / "articulation.json"
FORMAT = "animepipe-articulation-1"


@dataclass
class RealClip:
    """One tracked real clip.

    opening : ndarray, shape (n,)
        Inner-lip opening, mm (NaN: no face), at ``rate`` Hz from time 0.
    segments : list of (phone, start_s, end_s)
    asymmetry : float
        Left-right asymmetry of the inner-lip gap (NaN when unknown).
    """

    utterance: str
    speaker: str
    opening: np.ndarray
    rate: float
    segments: list
    asymmetry: float = float("nan")


# -- measurements from landmarks ------------------------------------------------------------

def opening_mm(landmarks: np.ndarray) -> np.ndarray:
    """Inner-lip gap over mouth width (MediaPipe 13-14 over 61-291) times the simulated face's
    mouth width: mm, shape (n_frames,)."""
    from animepipe.capture.video.landmarks import mouth_open_ratio

    return mouth_open_ratio(landmarks) * SIM_MOUTH_WIDTH_MM


def lip_asymmetry(landmarks: np.ndarray) -> float:
    """Median ``(g291 - g61) / (g291 + g61)`` of the side inner-lip gaps over open-mouth frames."""
    lm = np.asarray(landmarks, dtype=np.float64)
    g61 = np.linalg.norm(lm[:, 81] - lm[:, 178], axis=-1)
    g291 = np.linalg.norm(lm[:, 311] - lm[:, 402], axis=-1)
    tot = g61 + g291
    ok = np.isfinite(tot) & (tot > 0)
    if ok.sum() < 5:
        return float("nan")
    lo, hi = np.quantile(tot[ok], [0.05, 0.95])
    sel = ok & (tot >= lo + OPEN_SHARE * (hi - lo))
    if sel.sum() < 3:
        return float("nan")
    return float(np.median((g291[sel] - g61[sel]) / tot[sel]))


def segments_of_table(table) -> list:
    """(phone, start, end) rows of a phone table (columns phone, start, end; seconds)."""
    return [(normalize_phone(str(p)), float(s), float(e))
            for p, s, e in zip(table["phone"], table["start"], table["end"]) if float(e) > float(s)]


# -- the model ------------------------------------------------------------------------------

_PHONE_INDEX = {p: i for i, p in enumerate(PHONES)}
_VIS_INDEX = {v: i for i, v in enumerate(VISEME_NAMES)}


def _viseme(p: str) -> str:
    return PHONE_TO_VISEME.get(p, "silence")


def _design(clip: RealClip, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """(X over phones, shape (n_ok, n_phones), y (n_ok,)) of the frames with a face."""
    times = np.arange(len(clip.opening)) / clip.rate
    ok = np.isfinite(clip.opening)
    d = dominance(clip.segments, times[ok], alpha=params["alpha"], lead=params["lead"],
                  theta_scale=params["theta_scale"], anticipation=params["anticipation"])
    idx = np.array([_PHONE_INDEX.get(p, _PHONE_INDEX[SILENCE]) for p, _, _ in clip.segments], dtype=int)
    x = np.zeros((int(ok.sum()), len(PHONES)))
    if len(idx):
        np.add.at(x.T, idx, d)
    return x, clip.opening[ok]


def _solve(xs: list[np.ndarray], ys: list[np.ndarray], *, shrink: float = SHRINK, iters: int = ALT_ITERS):
    """Targets per phone (mm, bilabials 0) and per-clip gains; alternating least squares.

    Unknowns: viseme targets (the anchor's pinned at 0) and per-phone offsets (ridge
    ``shrink``) given the gains, on rows centred per clip (which removes the per-clip levels
    ``b_c`` exactly); then per-clip gains ``a_c`` (geometric mean 1) given the targets.
    """
    n_p, n_v = len(PHONES), len(VISEME_NAMES)
    m = np.zeros((n_p, n_v))  # phone -> viseme
    for p, i in _PHONE_INDEX.items():
        m[i, _VIS_INDEX[_viseme(p)]] = 1.0
    free_v = [j for j, v in enumerate(VISEME_NAMES) if v != ANCHOR]
    k1 = len(free_v)
    xc = [x - x.mean(0, keepdims=True) for x in xs]
    yc = [y - y.mean() for y in ys]
    # per clip: [X m (free visemes), X] -> Gram blocks (gain-free, scaled by a_c^2 / a_c later)
    zs = [np.hstack([(x @ m)[:, free_v], x]) for x in xc]
    grams = [z.T @ z for z in zs]
    zys = [z.T @ y for z, y in zip(zs, yc)]
    counts = sum(x.sum(0) for x in xs)
    gains = np.ones(len(xs))
    pen = np.zeros(k1 + n_p)
    pen[k1:] = shrink
    for _ in range(iters):
        g = sum(a * a * gm for a, gm in zip(gains, grams)) + np.diag(pen)
        b = sum(a * zy for a, zy in zip(gains, zys))
        sol = np.linalg.lstsq(g, b, rcond=None)[0]
        tv = np.zeros(n_v)
        tv[free_v] = sol[:k1]
        target = m @ tv + sol[k1:]
        target[counts < 1e-9] = (m @ tv)[counts < 1e-9]  # unseen phones: their viseme's target
        for c, (x, y) in enumerate(zip(xc, yc)):
            o = x @ target
            den = float(o @ o)
            gains[c] = max(float(o @ y) / den, 0.05) if den > 1e-12 else 1.0
        gm_ = float(np.exp(np.mean(np.log(gains))))
        gains = gains / gm_
        target, tv = target * gm_, tv * gm_
    return target, tv, gains


def _mean_r(xs, ys, target) -> float:
    rs = []
    for x, y in zip(xs, ys):
        o = x @ target
        if len(y) > 2 and np.std(o) > 1e-12 and np.std(y) > 1e-12:
            rs.append(float(np.corrcoef(o, y)[0, 1]))
    return float(np.mean(rs)) if rs else float("nan")


def _score(clips: list[RealClip], params: dict) -> tuple[float, tuple]:
    xs, ys = zip(*(_design(c, params) for c in clips))
    sol = _solve(list(xs), list(ys))
    return _mean_r(xs, ys, sol[0]), sol


def fit(clips: list[RealClip]) -> dict:
    """Fit the articulation table to tracked clips (deterministic).

    Parameters
    ----------
    clips : list of RealClip
        At least 2 clips with phones and a tracked face.

    Returns
    -------
    dict
        The table (:func:`save_table` format): ``phone_opening_mm``, ``viseme_opening_mm``,
        ``alpha``, ``lead_s``, ``theta_scale``, ``anticipation``, the per-speaker spread
        (``amplitude_log_sd``, ``rate_phones_per_s``, ``rate_log_sd``, ``asymmetry_mean``,
        ``asymmetry_sd``), the fit's ``mean_r`` (model against track, per-clip mean) and
        ``simulator_mean_r`` / ``simulator_mean_r_hand``: the simulated face's mouth opening from
        the same phones against the track, calibrated / hand-set (:func:`simulator_r`).
    """
    clips = [c for c in clips if c.segments and np.isfinite(c.opening).sum() > 5]
    if len(clips) < 2:
        raise ValueError(f"articulation fit needs at least 2 tracked clips with phones, got {len(clips)}")
    params = {"alpha": {v: 1.0 for v in VISEME_NAMES}, "lead": 0.02, "theta_scale": 1.0, "anticipation": 0.8}
    best = _score(clips, params)[0]
    # coordinate descent over grids: lead, rate scale, anticipation, then each viseme's dominance
    for _sweep in range(SWEEPS):
        for key, grid in (("lead", LEADS), ("theta_scale", THETA_SCALES), ("anticipation", ANTICIPATIONS)):
            for value in grid:
                r = _score(clips, {**params, key: value})[0]
                if r > best + 1e-9:
                    best, params = r, {**params, key: value}
        for v in VISEME_NAMES:
            for a in ALPHAS:
                trial = {**params, "alpha": {**params["alpha"], v: a}}
                r = _score(clips, trial)[0]
                if r > best + 1e-9:
                    best, params = r, trial
    r, (target, tv, _gains) = _score(clips, params)
    # a clip's articulation amplitude: its track's spread over the model's (geometric mean 1)
    amp_c = np.array([_sd_ratio(*_design(c, params), target) for c in clips])
    amp_c = amp_c / np.exp(np.nanmean(np.log(amp_c)))
    spk: dict[str, list[int]] = {}
    for i, c in enumerate(clips):
        spk.setdefault(c.speaker, []).append(i)
    amp = {s: float(np.exp(np.nanmean(np.log(amp_c[ix])))) for s, ix in spk.items()}
    rate = {s: _phone_rate([clips[i] for i in ix]) for s, ix in spk.items()}
    asym = {s: float(np.nanmedian([clips[i].asymmetry for i in ix])) for s, ix in spk.items()
            if np.isfinite([clips[i].asymmetry for i in ix]).any()}
    rates = np.array([v for v in rate.values() if np.isfinite(v)])
    asyms = np.array(list(asym.values()))
    counts = sum(_design(c, params)[0].sum(0) for c in clips)
    table = {
        "format": FORMAT,
        "units": "mm of inner-lip opening above the bilabials' (MediaPipe 13-14 gap over the 61-291 "
                 f"width, times the simulated face's {SIM_MOUTH_WIDTH_MM:g} mm rest mouth width)",
        "clips": len(clips), "speakers": len(spk),
        "frames": int(sum(np.isfinite(c.opening).sum() for c in clips)),
        "mean_r": round(r, 4),
        "lead_s": params["lead"], "theta_scale": params["theta_scale"],
        "anticipation": params["anticipation"],
        "alpha": {v: params["alpha"][v] for v in VISEME_NAMES},
        "viseme_opening_mm": {v: round(float(tv[j]), 3) for j, v in enumerate(VISEME_NAMES)},
        "phone_opening_mm": {p: round(float(target[i]), 3) for p, i in _PHONE_INDEX.items()},
        "phone_frames": {p: round(float(counts[i]), 1) for p, i in _PHONE_INDEX.items()},
        "amplitude_log_sd": round(_robust_sd(np.log(list(amp.values()))), 4),
        "rate_phones_per_s": round(float(np.exp(np.mean(np.log(rates)))), 3) if len(rates) else None,
        "rate_log_sd": round(_robust_sd(np.log(rates)), 4) if len(rates) else 0.0,
        "asymmetry_mean": round(float(np.median(asyms)), 4) if len(asyms) else 0.0,
        "asymmetry_sd": round(_robust_sd(asyms), 4) if len(asyms) else 0.0,
        "spread": "per speaker; sd = half the 16-84 % interquantile range (robust to alignment outliers)",
        "per_speaker": {s: {"amplitude": round(amp[s], 4), "rate_phones_per_s": round(rate[s], 3),
                            "asymmetry": round(asym.get(s, float("nan")), 4), "clips": len(spk[s])}
                        for s in sorted(spk)},
    }
    # the simulated face itself (its mouth opening from the same phones), hand-set vs fitted
    table["simulator_mean_r"] = round(simulator_r(clips, table=table), 4)
    table["simulator_mean_r_hand"] = round(simulator_r(clips, table=None), 4)
    return table


def simulator_r(clips: list[RealClip], *, table: dict | None, seed: int = 0) -> float:
    """Mean per-clip Pearson r of the simulated face's mouth opening (inner-lip gap over mouth
    width, neutral style, vowels with stress 1) from each clip's phones against its track.

    ``table``: the calibrated articulation; None: the hand-set one.
    """
    from animepipe.capture.simulate import articulation as art
    from animepipe.capture.simulate.face import build_face

    face = build_face()
    names = list(face.marker_names)
    iu, il = names.index("LIP_UI_0"), names.index("LIP_LI_0")
    cl, cr = names.index("LIP_CORNER_L"), names.index("LIP_CORNER_R")
    rs = []
    for c in clips:
        times = np.arange(len(c.opening)) / c.rate
        segs = [art.Segment(p, s, e, 1 if _viseme(p) in ("open", "rounded", "spread") else 0)
                for p, s, e in c.segments]
        rng = np.random.default_rng(seed)
        ctl = art.articulate(segs, times, style=art.STYLES["neutral"], rng=rng, lead=0.025, calibration=table)
        m = face.deform(ctl)
        ratio = np.linalg.norm(m[:, iu] - m[:, il], axis=-1) / np.linalg.norm(m[:, cl] - m[:, cr], axis=-1)
        ok = np.isfinite(c.opening)
        if ok.sum() > 2 and np.std(ratio[ok]) > 1e-12 and np.std(c.opening[ok]) > 1e-12:
            rs.append(float(np.corrcoef(ratio[ok], c.opening[ok])[0, 1]))
    return float(np.mean(rs)) if rs else float("nan")


def _sd_ratio(x: np.ndarray, y: np.ndarray, target: np.ndarray) -> float:
    o = x @ target
    so, sy = float(np.std(o)), float(np.std(y))
    return sy / so if so > 1e-12 and sy > 1e-12 else float("nan")


def _robust_sd(v) -> float:
    v = np.asarray([x for x in v if np.isfinite(x)], dtype=np.float64)
    if len(v) < 2:
        return 0.0
    lo, hi = np.quantile(v, [0.16, 0.84])
    return float((hi - lo) / 2)


def _phone_rate(clips: list[RealClip]) -> float:
    n = sum(sum(p != SILENCE for p, _, _ in c.segments) for c in clips)
    t = sum(sum(e - s for p, s, e in c.segments if p != SILENCE) for c in clips)
    return float(n / t) if t > 0 else float("nan")


# -- the table ------------------------------------------------------------------------------

def save_table(table: dict, path: str | Path) -> None:
    """Write the table as JSON (atomically; sorted keys, so refits give the same bytes)."""
    from animepipe.atomic import write_text

    write_text(path, json.dumps(table, indent=1, sort_keys=True, allow_nan=False, default=_nan_none) + "\n")


def _nan_none(x):
    raise TypeError(f"not JSON: {x!r}")


def load_table(path: str | Path | None = None) -> dict:
    """The committed calibration table (or the one at ``path``)."""
    from animepipe.errors import InputError

    p = Path(path) if path is not None else TABLE
    try:
        table = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise InputError(p, f"cannot read the articulation table: {e}") from None
    if table.get("format") != FORMAT:
        raise InputError(p, f"not an articulation table (format {table.get('format')!r}, expected {FORMAT})")
    return table


@dataclass(frozen=True)
class SpeakerTraits:
    """A simulated speaker's articulation: jaw amplitude, speaking-rate factor, lip asymmetry."""

    amplitude: float = 1.0
    rate: float = 1.0
    asymmetry: float = 0.0


def draw_speaker(table: dict, rng: np.random.Generator) -> SpeakerTraits:
    """A speaker drawn from the spread measured on the real tracks (log-normal amplitude and
    rate, normal asymmetry)."""
    return SpeakerTraits(amplitude=float(np.exp(rng.normal(0.0, table["amplitude_log_sd"]))),
                         rate=float(np.exp(rng.normal(0.0, table["rate_log_sd"]))),
                         asymmetry=float(rng.normal(table["asymmetry_mean"], table["asymmetry_sd"])))


# -- real clips from a bench lipsync work folder ---------------------------------------------

def clips_from_workdir(wd: Path, *, capture: Path | None = None, r: Path | None = None,
                       corpora: tuple[str, ...] | None = None,
                       exclude_speakers: set[str] | None = None) -> list[RealClip]:
    """The tracked clips of a ``bench lipsync`` work folder (``landmarks/``, ``capture/``, ``R/phones``;
    ``capture`` and ``r``: other capture and R folders than those).

    ``corpora``: only utterances whose id starts with one of them (``grid``, ``lrs2``, ``cremad``,
    ``real2``); ``exclude_speakers``: leave those speakers out (a fold's held-out speakers).
    """
    import pandas as pd

    from animepipe.layout import Layout, capture_layout
    from animepipe.speech.align import load_phones

    wd = Path(wd)
    facts = pd.read_csv(capture_layout(capture or wd / "capture").speakers(), sep="\t")
    lr = Layout(r or wd / "R")
    out = []
    for row in facts.to_dict("records"):
        u, spk = str(row["utterance"]), str(row["speaker"])
        if corpora is not None and u.split("_")[0] not in corpora:
            continue
        if exclude_speakers and spk in exclude_speakers:
            continue
        lp, pp = wd / "landmarks" / f"{u}.npz", Path(lr.phones(u))
        if not (lp.exists() and pp.exists()):
            continue
        with np.load(lp) as z:
            lm, rate = z["landmarks"], float(z["rate"])
        out.append(RealClip(utterance=u, speaker=spk, opening=opening_mm(lm), rate=rate,
                            segments=segments_of_table(load_phones(pp)), asymmetry=lip_asymmetry(lm)))
    return out


def fit_real(shared: Path, wd: Path, *, cfg: dict, corpora: tuple[str, ...] | None = None) -> dict:
    """Track and align the real clips of ``shared`` in ``wd`` (cached) and fit the table to them.

    The same preparation as ``bench lipsync`` (:func:`animepipe.bench.lipsync.prepare_real`):
    a ``bench lipsync --workdir W`` run and ``articulation-fit --workdir W/lipsync`` share it.
    """
    from animepipe.bench.lipsync import prepare_real
    from animepipe.capture.video import mediapipe_available
    from animepipe.errors import InputError

    if not (Path(shared) / "real").is_dir():
        raise InputError(Path(shared) / "real", "real clips missing")
    if not mediapipe_available():
        raise InputError(None, "articulation-fit needs mediapipe 0.10.14: pip install -e '.[video]'")
    cap, r, _, _ = prepare_real(Path(shared), Path(wd), cfg=cfg, corpora=corpora)
    table = fit(clips_from_workdir(Path(wd), capture=cap, r=r))
    table["corpora"] = list(corpora) if corpora else ["grid", "lrs2", "cremad", "real2"]
    return table
