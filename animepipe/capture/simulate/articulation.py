"""Facial motion from speech: phones -> face controls, emotion expression, blinks, head motion.

Articulation follows Cohen & Massaro (1993): each phone has a target per control and a
dominance function ``D(t) = alpha * exp(-theta * |t - centre|)`` (different rates before and
after its centre); a control's value is the dominance-weighted mean of the targets, so
neighbouring phones coarticulate and strongly dominant gestures (lip closure on /p b m/,
lower lip to teeth on /f v/) win over weak ones (/h/, /k/). All times are seconds.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from animepipe.vocab import PHONE_TO_VISEME, SILENCE, normalize_phone

#: controls articulated by phones (the rest are expression)
ARTIC = ("jaw", "closure", "round", "spread", "labiodental", "upper_lip_raise")

# (jaw deg, closure, round, spread, labiodental, upper_lip_raise) targets per viseme, and
# dominance per control
_VISEME_TARGET = {
    "bilabial": (1.2, 1.0, 0.0, 0.0, 0.0, 0.0),
    "labiodental": (2.0, 0.55, 0.0, 0.1, 1.0, 0.3),
    "dental": (3.0, 0.0, 0.0, 0.2, 0.0, 0.2),
    "alveolar": (2.5, 0.0, 0.0, 0.2, 0.0, 0.0),
    "postalveolar": (2.5, 0.0, 0.7, 0.0, 0.0, 0.2),
    "velar": (3.5, 0.0, 0.0, 0.0, 0.0, 0.0),
    "approximant_r": (3.0, 0.0, 0.5, 0.0, 0.0, 0.0),
    "rounded": (3.0, 0.0, 1.0, 0.0, 0.0, 0.0),
    "spread": (3.5, 0.0, 0.0, 0.8, 0.0, 0.1),
    "open": (7.0, 0.0, 0.0, 0.2, 0.0, 0.3),
    "silence": (0.3, 0.6, 0.0, 0.0, 0.0, 0.0),
}
_VISEME_ALPHA = {
    "bilabial": (1.5, 6.0, 0.6, 0.6, 0.8, 0.6),
    "labiodental": (1.2, 4.0, 0.6, 0.6, 5.0, 0.6),
    "dental": (1.0, 0.8, 0.6, 0.6, 0.8, 0.6),
    "alveolar": (1.2, 0.8, 0.5, 0.6, 0.8, 0.6),
    "postalveolar": (1.0, 0.8, 2.0, 0.6, 0.8, 0.6),
    "velar": (0.6, 0.6, 0.3, 0.4, 0.6, 0.4),
    "approximant_r": (0.8, 0.6, 1.2, 0.6, 0.6, 0.6),
    "rounded": (1.5, 0.8, 3.0, 1.5, 0.8, 0.8),
    "spread": (1.5, 0.8, 1.5, 2.0, 0.8, 0.8),
    "open": (2.0, 0.8, 1.0, 1.0, 0.8, 1.0),
    "silence": (0.8, 0.8, 0.5, 0.5, 0.5, 0.5),
}
# phone-specific jaw (deg) and lip targets that refine the viseme class
_PHONE_JAW = {"AA": 9.0, "AE": 8.0, "AH": 6.0, "AW": 8.0, "AY": 8.0, "EH": 6.0, "AO": 7.0, "OW": 5.0,
              "OY": 6.0, "UH": 3.5, "UW": 2.5, "W": 2.0, "IY": 2.5, "IH": 4.0, "EY": 5.0, "Y": 2.5,
              "S": 1.5, "Z": 1.5, "ER": 3.5}
_PHONE_ROUND = {"AO": 0.55, "OW": 0.8, "OY": 0.6, "UH": 0.5, "UW": 1.0, "W": 1.0, "AW": 0.3}
_PHONE_SPREAD = {"IY": 1.0, "IH": 0.6, "EY": 0.7, "Y": 0.9, "AE": 0.4}
_LOW_DOMINANCE = {"HH": 0.15}  # /h/ takes the shape of the vowel that follows

#: expression offsets per emotion (control -> activation at intensity 1)
EXPRESSION = {
    "neutral": {},
    "happy": {"smile": 0.85, "spread": 0.25, "brow_raise": 0.3},
    "sad": {"corner_down": 0.75, "brow_inner_up": 0.85, "blink": 0.12},
    "angry": {"brow_lower": 1.0, "press": 0.65, "upper_lip_raise": 0.2},
    "frustrated": {"brow_lower": 0.55, "brow_inner_up": 0.35, "corner_down": 0.45, "press": 0.3},
}


@dataclass(frozen=True)
class Style:
    """How an emotion changes articulation and head motion.

    jaw_scale : float
        Multiplies jaw opening. theta_scale: multiplies the dominance rates (smaller is slower,
        smoother motion). head_amp : float, head-motion amplitude. head_pitch : float, mean
        head pitch in degrees (negative: looking down). blink_rate : blinks per second.
    """

    jaw_scale: float
    theta_scale: float
    head_amp: float
    head_pitch: float
    blink_rate: float
    accent: str  # upper-face gesture on stressed syllables: brow_raise or brow_lower


STYLES = {
    "neutral": Style(1.0, 1.0, 1.0, 0.0, 0.30, "brow_raise"),
    "happy": Style(1.12, 1.1, 1.35, 2.5, 0.30, "brow_raise"),
    "sad": Style(0.6, 0.65, 0.5, -6.0, 0.20, "brow_inner_up"),
    "angry": Style(1.25, 1.3, 1.6, -2.0, 0.35, "brow_lower"),
    "frustrated": Style(0.9, 0.95, 1.15, -1.5, 0.45, "brow_lower"),
}


@dataclass(frozen=True)
class Segment:
    """A phone with its times (seconds) and stress (0, 1, 2; consonants 0)."""

    phone: str
    start: float
    end: float
    stress: int = 0


def _targets(seg: Segment) -> tuple[np.ndarray, np.ndarray]:
    vis = PHONE_TO_VISEME.get(seg.phone, "silence")
    t = np.array(_VISEME_TARGET[vis], float)
    a = np.array(_VISEME_ALPHA[vis], float)
    if seg.phone in _PHONE_JAW:
        t[0] = _PHONE_JAW[seg.phone]
    if seg.phone in _PHONE_ROUND:
        t[2] = _PHONE_ROUND[seg.phone]
    if seg.phone in _PHONE_SPREAD:
        t[3] = _PHONE_SPREAD[seg.phone]
    if vis in ("open", "rounded", "spread") and seg.phone not in ("W", "Y"):
        t[0] *= {2: 1.15, 1: 1.0, 0: 0.8}[seg.stress]
    if seg.phone in _LOW_DOMINANCE:
        a = a * _LOW_DOMINANCE[seg.phone]
    return t, a


def articulate(segments: list[Segment], times: np.ndarray, *, style: Style, rng: np.random.Generator,
               amplitude: float = 1.0, lead: float = 0.02,
               calibration: dict | None = None) -> dict[str, np.ndarray]:
    """Cohen-Massaro coarticulation of the articulatory controls.

    Parameters
    ----------
    segments : list of Segment
        The phones in time order (silences included).
    times : ndarray, shape (n_frames,)
        Frame times, seconds.
    style : Style
        The emotion's articulation style.
    rng : Generator
        Per-take variation (dominance rates and per-phone target jitter).
    amplitude : float
        Per-take scale of the jaw opening.
    lead : float
        How far (s) the visible gesture leads the sound.
    calibration : dict, optional
        An articulation table fitted on tracked real faces
        (:mod:`animepipe.capture.simulate.calibrate`): the jaw follows its per-phone opening
        targets and dominance (mm, turned into degrees by the face's opening per degree), and
        every control its timing (``lead_s``, ``theta_scale``, ``anticipation``; ``lead`` is
        then a per-take jitter around ``lead_s``). None: the hand-set model.

    Returns
    -------
    dict of str to ndarray, shape (n_frames,)
        One curve per control in :data:`ARTIC` (``jaw`` in degrees).
    """
    if calibration is not None:
        return _articulate_calibrated(segments, times, style=style, rng=rng, amplitude=amplitude,
                                      jitter=lead - 0.025, table=calibration)
    n_seg = len(segments)
    tgt = np.zeros((n_seg, len(ARTIC)))
    alpha = np.zeros((n_seg, len(ARTIC)))
    centre = np.zeros(n_seg)
    for i, seg in enumerate(segments):
        tgt[i], alpha[i] = _targets(seg)
        centre[i] = 0.5 * (seg.start + seg.end) - lead
    tgt[:, 0] *= style.jaw_scale * amplitude * rng.uniform(0.9, 1.1, n_seg)
    tgt[:, 2:6] *= rng.uniform(0.9, 1.1, (n_seg, 4))
    # dominance rates (1/s): shorter phones fall off faster; anticipation slower than carry-over
    dur = np.array([max(s.end - s.start, 0.03) for s in segments])
    theta = style.theta_scale * rng.uniform(0.9, 1.1) * np.clip(1.6 / dur, 10.0, 40.0)
    dt = times[None, :] - centre[:, None]  # (n_seg, n_frames)
    rate = np.where(dt < 0, 0.8 * theta[:, None], theta[:, None])
    dom = np.exp(-rate * np.abs(dt))  # (n_seg, n_frames)
    out = {}
    for k, name in enumerate(ARTIC):
        w = alpha[:, k:k + 1] * dom
        out[name] = (w * tgt[:, k:k + 1]).sum(0) / np.maximum(w.sum(0), 1e-12)
    return out


#: the simulated face's rest mouth width (LIP_CORNER_L to LIP_CORNER_R), mm
SIM_MOUTH_WIDTH_MM = 53.0


def _viseme(p: str) -> str:
    return PHONE_TO_VISEME.get(p, "silence")


def dominance(segments: list, times: np.ndarray, *, alpha: dict, lead: float, theta_scale: float,
              anticipation: float) -> np.ndarray:
    """Normalised dominance weights, shape (n_segments, n_frames) (columns sum to 1)."""
    if not segments:
        return np.zeros((0, len(times)))
    mid = np.array([0.5 * (s + e) for _, s, e in segments]) - lead
    dur = np.array([max(e - s, 0.03) for _, s, e in segments])
    theta = theta_scale * np.clip(1.6 / dur, 10.0, 40.0)
    a = np.array([alpha[_viseme(p)] for p, _, _ in segments])
    dt = times[None, :] - mid[:, None]
    rate = np.where(dt < 0, anticipation * theta[:, None], theta[:, None])
    w = a[:, None] * np.exp(-rate * np.abs(dt))
    return w / np.maximum(w.sum(0, keepdims=True), 1e-300)


def opening_curve(segments: list, times: np.ndarray, *, table: dict, rng: np.random.Generator | None = None,
                  stress: list[int] | None = None) -> np.ndarray:
    """The calibrated opening (mm, >= 0) of a phone sequence at ``times`` (s), shape (n_frames,).

    ``rng``: per-phone target jitter (+-10 %), as the hand-set model has.
    """
    segs = [(normalize_phone(p), s, e) for p, s, e in segments]
    d = dominance(segs, times, alpha=table["alpha"], lead=table["lead_s"], theta_scale=table["theta_scale"],
                  anticipation=table["anticipation"])
    vt, pt = table["viseme_opening_mm"], table["phone_opening_mm"]
    t = np.array([pt.get(p, vt[_viseme(p)]) for p, _, _ in segs])
    if stress is not None:
        vowel = np.array([_viseme(p) in ("open", "rounded", "spread") and p not in ("W", "Y")
                          for p, _, _ in segs])
        t = np.where(vowel, t * np.array([{2: 1.15, 1: 1.0, 0: 0.8}.get(int(s), 1.0) for s in stress]), t)
    if rng is not None:
        t = t * rng.uniform(0.9, 1.1, len(t))
    return np.clip(t @ d, 0.0, None) if len(t) else np.zeros(len(times))


def jaw_for_opening(opening: np.ndarray) -> np.ndarray:
    """Jaw angle (degrees) that opens the simulated face's inner lips (LIP_UI_0 - LIP_LI_0) by
    ``opening`` mm over its rest gap (lips unsealed, no other control)."""
    grid, gain = _jaw_opening_curve()
    return np.interp(np.asarray(opening, float), gain, grid)


def jaw_matching(opening: np.ndarray, controls: dict[str, np.ndarray]) -> np.ndarray:
    """Jaw angle (degrees) per frame that gives the simulated face the mouth opening ``opening``
    (mm; the inner-lip gap over mouth width of the table's units) with the other controls as
    they are: rounding and spreading change the mouth width, closure and the labiodental
    gesture the lips, so the jaw makes up the rest and the face's gap-over-width follows the
    calibrated curve. Shape (n_frames,).
    """
    from animepipe.capture.simulate.face import build_face

    face = build_face()
    names = list(face.marker_names)
    sel = [names.index(n) for n in ("LIP_UI_0", "LIP_LI_0", "LIP_CORNER_L", "LIP_CORNER_R")]
    vert = face.marker_vertex[sel]
    others = {k: v for k, v in controls.items() if k != "jaw"}
    m = face.deform(others, vertices=vert) if others else face.deform({"jaw": np.zeros(len(opening))},
                                                                       vertices=vert)
    gap0 = np.linalg.norm(m[:, 0] - m[:, 1], axis=-1)
    width = np.linalg.norm(m[:, 2] - m[:, 3], axis=-1)
    rest = face.vertices[vert]
    rest_gap, rest_width = np.linalg.norm(rest[0] - rest[1]), np.linalg.norm(rest[2] - rest[3])
    want = (rest_gap + np.asarray(opening, float)) / rest_width * width
    follow = 1.0 - np.asarray(controls.get("closure", 0.0), float) * float(face.lip_seal[vert[1]])
    return jaw_for_opening(np.maximum(want - gap0, 0.0) / np.maximum(follow, 0.2))


@functools.lru_cache(maxsize=1)
def _jaw_opening_curve() -> tuple[np.ndarray, np.ndarray]:
    """(jaw degrees, inner-lip opening mm over rest) of the simulated face, 0..40 degrees."""
    from animepipe.capture.simulate.face import build_face

    face = build_face()
    names = list(face.marker_names)
    iu, il = names.index("LIP_UI_0"), names.index("LIP_LI_0")
    grid = np.linspace(0.0, 40.0, 161)
    m = face.deform({"jaw": grid})
    gap = np.linalg.norm(m[:, iu] - m[:, il], axis=-1)
    return grid, np.maximum.accumulate(gap - gap[0])


def _articulate_calibrated(segments: list[Segment], times: np.ndarray, *, style: Style,
                           rng: np.random.Generator, amplitude: float, jitter: float,
                           table: dict) -> dict[str, np.ndarray]:
    """:func:`articulate` with a fitted table: jaw from the fitted opening, fitted timing."""
    n_seg = len(segments)
    tab = {**table, "lead_s": float(table["lead_s"]) + float(jitter)}
    tab["theta_scale"] = float(table["theta_scale"]) * style.theta_scale * rng.uniform(0.9, 1.1)
    segs = [(s.phone, s.start, s.end) for s in segments]
    opening = opening_curve(segs, times, table=tab, rng=rng, stress=[s.stress for s in segments])
    out = {}
    tgt = np.zeros((n_seg, len(ARTIC)))
    alpha = np.zeros((n_seg, len(ARTIC)))
    for i, seg in enumerate(segments):
        tgt[i], alpha[i] = _targets(seg)
    tgt[:, 2:6] *= rng.uniform(0.9, 1.1, (n_seg, 4))
    ones = {v: 1.0 for v in tab["alpha"]}
    dom = dominance(segs, times, alpha=ones, lead=tab["lead_s"], theta_scale=tab["theta_scale"],
                    anticipation=float(tab["anticipation"]))
    for k, name in enumerate(ARTIC[1:], start=1):
        w = alpha[:, k:k + 1] * dom
        out[name] = (w * tgt[:, k:k + 1]).sum(0) / np.maximum(w.sum(0), 1e-12)
    # the jaw makes the face's gap over width follow the calibrated opening, the other controls as they are
    return {"jaw": jaw_matching(opening * style.jaw_scale * amplitude, out), **out}


def apply_asymmetry(markers: np.ndarray, rest: np.ndarray, *, names: list[str], lips: list[str],
                    asymmetry: float, half_width: float = 26.5) -> np.ndarray:
    """Scale the lip markers' motion by ``1 + asymmetry * x / half_width`` (x: head coordinates,
    subject's left positive): one side of the mouth moves more than the other.

    markers : ndarray, shape (n_frames, n_markers, 3), head coordinates (mm); rest : (n_markers, 3).
    """
    if not asymmetry:
        return markers
    sel = np.array([n in set(lips) for n in names])
    gain = 1.0 + float(asymmetry) * np.clip(rest[:, 0] / half_width, -1.0, 1.0)
    out = markers.copy()
    out[:, sel] = rest[None, sel] + (markers[:, sel] - rest[None, sel]) * gain[None, sel, None]
    return out


def _smooth(x: np.ndarray, rate: float, cutoff: float) -> np.ndarray:
    """Zero-phase Gaussian low-pass (``cutoff`` Hz = the -3 dB point), edges padded."""
    n = len(x)
    pad = np.concatenate([np.full(n, x[0]), x, np.full(n, x[-1])])
    f = np.fft.rfftfreq(3 * n, 1.0 / rate)
    gain = np.exp(-np.log(2) / 2 * (f / cutoff) ** 2)
    return np.fft.irfft(np.fft.rfft(pad) * gain, 3 * n)[n:2 * n]


def expression(segments: list[Segment], times: np.ndarray, *, emotion: str, style: Style,
               intensity: float, rng: np.random.Generator, rate: float) -> dict[str, np.ndarray]:
    """Emotion-specific expression curves: a sustained expression plus accents on stressed
    vowels (brow raise for neutral/happy, brow lowering for angry/frustrated...)."""
    n = len(times)
    out: dict[str, np.ndarray] = {}
    drift = _smooth(rng.normal(size=n), rate, 0.4)
    drift = 0.15 * drift / (np.abs(drift).max() + 1e-9)
    speech = [s for s in segments if s.phone != SILENCE]
    onset = speech[0].start if speech else 0.0
    ramp = 0.7 + 0.3 * np.clip((times - onset + 0.3) / 0.6, 0, 1)
    for name, value in EXPRESSION[emotion].items():
        out[name] = value * intensity * ramp * (1 + drift)
    accent = np.zeros(n)
    for s in segments:
        if s.stress == 2 and PHONE_TO_VISEME.get(s.phone) in ("open", "rounded", "spread"):
            dtv = times - s.start
            accent += np.where(dtv > 0, (dtv / 0.12) * np.exp(1 - dtv / 0.12), 0.0) * rng.uniform(0.5, 1.0)
    gain = {"neutral": 0.25, "happy": 0.35, "sad": 0.2, "angry": 0.4, "frustrated": 0.3}[emotion]
    out[style.accent] = out.get(style.accent, np.zeros(n)) + gain * intensity * np.clip(accent, 0, 1.5)
    return out


def blinks(times: np.ndarray, *, style: Style, rng: np.random.Generator) -> tuple[np.ndarray, list[float]]:
    """Blink curve (0 open .. 1 closed) from a Poisson process; returns (curve, blink times)."""
    dur = times[-1] if len(times) else 0.0
    t, starts = rng.uniform(0.0, 1.0 / style.blink_rate), []
    while t < dur:
        starts.append(float(t))
        t += max(0.4, rng.exponential(1.0 / style.blink_rate))
    curve = np.zeros_like(times)
    for t0 in starts:
        a = times - t0
        close = np.clip(a / 0.06, 0, 1)
        opening = np.clip(1 - (a - 0.09) / 0.12, 0, 1)
        curve = np.maximum(curve, np.where(a < 0.09, close, opening) * (a >= 0))
    return curve, starts


def _euler(pitch: np.ndarray, yaw: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) from degrees: pitch about x, yaw about y, roll about z."""
    p, y, r = (np.radians(v) for v in (pitch, yaw, roll))
    n = len(p)
    rx = np.zeros((n, 3, 3))
    ry = np.zeros((n, 3, 3))
    rz = np.zeros((n, 3, 3))
    rx[:, 0, 0] = 1
    rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = np.cos(p), -np.sin(p), np.sin(p), np.cos(p)
    ry[:, 1, 1] = 1
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 2, 0], ry[:, 2, 2] = np.cos(y), np.sin(y), -np.sin(y), np.cos(y)
    rz[:, 2, 2] = 1
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = np.cos(r), -np.sin(r), np.sin(r), np.cos(r)
    return ry @ rx @ rz


#: head coordinates (x left, y up, z forward) -> world (x, y horizontal, z up), head at 1.6 m
HEAD_TO_WORLD = np.array([[1.0, 0, 0, 120.0], [0, 0, -1.0, -350.0], [0, 1.0, 0, 1620.0], [0, 0, 0, 1.0]])


def head_motion(segments: list[Segment], times: np.ndarray, energy: np.ndarray, *, emotion: str,
                style: Style, rng: np.random.Generator, rate: float) -> np.ndarray:
    """Rigid head transform per frame (head -> world), shape (n_frames, 4, 4), mm.

    Pitch nods follow the prosody: a gamma-shaped nod after each stressed vowel, scaled by the
    speech energy there; yaw, roll and translation drift slowly (low-passed noise); the mean
    pitch and the amplitudes depend on the emotion.
    """
    n = len(times)
    amp = style.head_amp * rng.uniform(0.85, 1.15)
    nod = np.zeros(n)
    for s in segments:
        if s.stress == 2:
            i = min(n - 1, max(0, int(round(s.start * rate))))
            dtv = times - s.start - 0.05
            nod += np.where(dtv > 0, (dtv / 0.15) * np.exp(1 - dtv / 0.15), 0.0) * (0.4 + energy[i])
    def drift(cut: float, scale: float) -> np.ndarray:
        x = _smooth(np.cumsum(rng.normal(size=n)) / np.sqrt(rate), rate, cut)
        return scale * (x - x.mean())
    pitch = style.head_pitch + amp * (-2.0 * nod + 1.2 * energy) + drift(0.8, amp * 1.5)
    yaw = drift(0.6, amp * 2.5)
    roll = drift(0.6, amp * 1.2)
    if emotion == "frustrated":  # small head shakes
        yaw += amp * 1.2 * np.sin(2 * np.pi * 2.2 * times + rng.uniform(0, 6.28)) * np.clip(energy, 0, 1)
    rot = _euler(pitch, yaw, roll)
    trans = np.stack([drift(0.5, amp * 2.0), drift(0.5, amp * 1.5), drift(0.5, amp * 2.5)], axis=1)
    if emotion == "angry":
        trans[:, 2] += 6.0 * np.clip(energy, 0, 1)  # leans forward when loud
    local = np.tile(np.eye(4), (n, 1, 1))
    local[:, :3, :3] = rot
    local[:, :3, 3] = trans
    return HEAD_TO_WORLD[None] @ local
