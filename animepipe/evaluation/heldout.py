"""Held-out regression metrics: synthesized (or baseline) motion against the recorded motion.

Every metric compares markers in head coordinates (rigid head motion removed), in mm:

``lip_rmse_mm``
    Root mean square of the 3-D distance between synthesized and recorded lip markers, over
    all lip markers and frames.
``lve_mm``
    Lip vertex error as in the 3-D talking-face literature (e.g. MeshTalk, FaceFormer): the
    largest lip-marker distance of each frame, averaged over frames.
``mouth_open_corr``
    Pearson correlation over frames of the mouth opening (the distance between two lip
    markers, by default the pair whose distance varies most in the recorded motion).
``upper_dyn_dev``
    Upper-face dynamics deviation: ``|v_syn - v_rec| / v_rec`` where v is the RMS speed of the
    upper-face markers (mm/s); 0 means the synthesized brows move as much as the recorded ones.

The table has one row per (utterance, method) plus one ``overall`` row per method, where
RMSE pools the squared errors of all frames, LVE averages over all frames, and the
correlation and deviation are means over utterances.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from animepipe.track import Track, interp_gaps

log = logging.getLogger(__name__)

METRICS = ("lip_rmse_mm", "lve_mm", "mouth_open_corr", "upper_dyn_dev")
OVERALL = "overall"
#: The baselines' figures in the metric tables: method -> prefix (for :func:`summary_metrics`).
BASELINE_PREFIXES = {"mean_pose": "baseline_mean_pose_", "ridge": "baseline_ridge_"}


def _common(recorded: Track, predicted: Track, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Markers (T, n, 3) of both tracks for ``names``, cut to the shorter length."""
    n = min(recorded.n_frames, predicted.n_frames)
    if abs(recorded.n_frames - predicted.n_frames) > max(3, 0.02 * recorded.n_frames):
        log.warning("lengths differ: recorded %d frames, predicted %d", recorded.n_frames, predicted.n_frames)
    return recorded.markers[:n, recorded.index(list(names))], predicted.markers[
        :n, predicted.index(list(names))
    ]


def mouth_pair(tracks: Sequence[Track], *, names: Sequence[str]) -> tuple[str, str]:
    """The two lip markers whose distance varies most over the given (recorded) tracks."""
    names = list(names)
    if len(names) < 2:
        raise ValueError("need at least two lip markers for the mouth opening")
    best, pair = -1.0, (names[0], names[1])
    iu = np.triu_indices(len(names), k=1)
    var = np.zeros(len(iu[0]))
    for t in tracks:
        m = t.markers[:, t.index(names)]
        d = np.linalg.norm(m[:, :, None, :] - m[:, None, :, :], axis=-1)[:, iu[0], iu[1]]
        var += np.nan_to_num(np.nanvar(d, axis=0))
    k = int(np.argmax(var))
    best = var[k]
    pair = (names[iu[0][k]], names[iu[1][k]])
    log.debug("mouth opening from %s-%s (variance %.3g mm^2)", *pair, best)
    return pair


def mouth_opening(track: Track, pair: tuple[str, str]) -> np.ndarray:
    """Distance (mm) between the two mouth markers per frame, shape (n_frames,)."""
    i, j = track.index(list(pair))
    return np.linalg.norm(track.markers[:, i] - track.markers[:, j], axis=1)


def _rms_speed(m: np.ndarray, rate: float) -> float:
    v = np.linalg.norm(np.diff(m, axis=0), axis=-1) * rate
    return float(np.sqrt(np.nanmean(v**2))) if v.size else float("nan")


def utterance_metrics(
    recorded: Track, predicted: Track, *, lips: Sequence[str], upper: Sequence[str], mouth: tuple[str, str]
) -> dict[str, float]:
    """The four metrics of one utterance plus the sums the overall row needs.

    Returns
    -------
    dict
        METRICS, and ``n_frames``, ``sq_sum`` (sum of squared lip distances) and ``n_sq``
        (their count), ``lve_sum``, ``n_lve``.
    """
    rec, pred = _common(recorded, predicted, lips)
    d = np.linalg.norm(rec - pred, axis=-1)  # (T, n_lips), mm
    ok = np.isfinite(d)
    sq_sum, n_sq = float(np.sum(d[ok] ** 2)), int(ok.sum())
    frame_ok = ok.any(axis=1)
    worst = np.where(ok, d, -np.inf).max(axis=1)[frame_ok]
    n = rec.shape[0]
    o_rec = mouth_opening(recorded, mouth)[:n]
    o_pred = mouth_opening(predicted, mouth)[:n]
    good = np.isfinite(o_rec) & np.isfinite(o_pred)
    if good.sum() > 2 and np.std(o_rec[good]) > 0 and np.std(o_pred[good]) > 0:
        corr = float(np.corrcoef(o_rec[good], o_pred[good])[0, 1])
    else:
        corr = float("nan")
    ur, up = _common(recorded, predicted, upper)
    v_rec, v_pred = _rms_speed(ur, recorded.rate), _rms_speed(up, predicted.rate)
    dyn = abs(v_pred - v_rec) / v_rec if v_rec > 0 else float("nan")
    return {
        "lip_rmse_mm": float(np.sqrt(sq_sum / max(n_sq, 1))),
        "lve_mm": float(worst.mean()) if worst.size else float("nan"),
        "mouth_open_corr": corr,
        "upper_dyn_dev": float(dyn),
        "n_frames": n,
        "sq_sum": sq_sum,
        "n_sq": n_sq,
        "lve_sum": float(worst.sum()),
        "n_lve": int(worst.size),
    }


def heldout_table(
    recorded: Mapping[str, Track],
    predictions: Mapping[str, Mapping[str, Track]],
    *,
    lips: Sequence[str] | None = None,
    upper: Sequence[str] | None = None,
    mouth: tuple[str, str] | None = None,
) -> pd.DataFrame:
    """Per-utterance and overall metrics of several methods.

    Parameters
    ----------
    recorded : mapping utterance -> Track
        The recorded (cleaned) motion.
    predictions : mapping method -> (mapping utterance -> Track)
        E.g. ``{"anime": ..., "mean_pose": ..., "ridge": ...}``; every method covers every utterance.
    lips, upper : sequence of str, optional
        Marker labels of the two groups; by default the first recorded track's groups.
    mouth : (str, str), optional
        The mouth-opening pair; chosen from the recorded motion by default.

    Returns
    -------
    DataFrame
        Columns utterance, method, n_frames and METRICS; ``overall`` rows last.
    """
    utts = list(recorded)
    lips = recorded[utts[0]].groups["lips"] if lips is None else lips
    upper = recorded[utts[0]].groups["upper"] if upper is None else upper
    if mouth is None:
        mouth = mouth_pair([recorded[u] for u in utts], names=lips)
    rows = []
    for method, preds in predictions.items():
        missing = [u for u in utts if u not in preds]
        if missing:
            raise KeyError(f"method {method!r} lacks utterances {missing[:5]}")
        for u in utts:
            rows.append(
                {
                    "utterance": u,
                    "method": method,
                    **utterance_metrics(recorded[u], preds[u], lips=lips, upper=upper, mouth=mouth),
                }
            )
    df = pd.DataFrame(rows)
    overall = []
    for method, g in df.groupby("method", sort=False):
        overall.append(
            {
                "utterance": OVERALL,
                "method": method,
                "n_frames": int(g["n_frames"].sum()),
                "lip_rmse_mm": float(np.sqrt(g["sq_sum"].sum() / max(g["n_sq"].sum(), 1))),
                "lve_mm": float(g["lve_sum"].sum() / max(g["n_lve"].sum(), 1)),
                "mouth_open_corr": float(g["mouth_open_corr"].mean()),
                "upper_dyn_dev": float(g["upper_dyn_dev"].mean()),
            }
        )
    out = pd.concat([df, pd.DataFrame(overall)], ignore_index=True)
    out.attrs["mouth"] = list(mouth)
    return out[["utterance", "method", "n_frames", *METRICS]]


def config_mouth(config: dict | None) -> tuple[str, str] | None:
    """The mouth-opening pair the config names (``synthesis.evaluate.mouth``), or None."""
    mouth = ((config or {}).get("synthesis") or {}).get("evaluate", {}).get("mouth")
    return tuple(mouth) if mouth else None


def summary_metrics(
    table: pd.DataFrame, *, method: str = "anime", baselines: Mapping[str, str] | None = None
) -> dict[str, float]:
    """Overall figures as ``{metric: value}`` (for the regression stage's metric tables).

    ``baselines`` maps a method to a prefix: ``{"mean_pose": "baseline_mean_pose_"}`` adds
    ``baseline_mean_pose_lip_rmse_mm`` and so on.
    """
    ov = table[table["utterance"] == OVERALL].set_index("method")
    out = {m: float(ov.loc[method, m]) for m in METRICS}
    for b, prefix in (baselines or {}).items():
        if b in ov.index:
            out.update({prefix + m: float(ov.loc[b, m]) for m in METRICS})
    return out


def plot_heldout(
    table: pd.DataFrame,
    path: str | os.PathLike,
    *,
    traces: Mapping[str, np.ndarray] | None = None,
    rate: float = 120.0,
    title: str = "held-out regression",
) -> None:
    """Bar chart of lip RMSE and LVE per utterance and method, and (optionally) mouth-opening traces.

    Parameters
    ----------
    traces : mapping label -> ndarray (T,), optional
        Mouth opening curves (mm) of one utterance, e.g. recorded and each method.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from animepipe.atomic import atomic_path

    methods = list(dict.fromkeys(table["method"]))
    utts = list(dict.fromkeys(table["utterance"]))
    n_rows = 3 if traces else 2
    fig, axes = plt.subplots(n_rows, 1, figsize=(max(6.0, 0.6 * len(utts) * len(methods) + 2), 3.2 * n_rows))
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(utts))
    for ax, metric, label in ((axes[0], "lip_rmse_mm", "lip RMSE (mm)"), (axes[1], "lve_mm", "LVE (mm)")):
        for k, m in enumerate(methods):
            sub = table[table["method"] == m].set_index("utterance").reindex(utts)
            ax.bar(x + (k - (len(methods) - 1) / 2) * width, sub[metric].to_numpy(float), width, label=m)
        ax.set_xticks(x)
        ax.set_xticklabels(utts, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title(title)
    if traces:
        ax = axes[2]
        for label, y in traces.items():
            ax.plot(np.arange(len(y)) / rate, y, label=label, lw=1.2 if label == "recorded" else 0.9)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mouth opening (mm)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------- database-level helpers
def _utt_files(db: os.PathLike | str, utt: str) -> dict[str, str]:
    from animepipe.layout import Layout

    r = Layout(db)
    return {
        "track": r.track(utt),
        "phones": r.phones(utt),
        "prosody": r.prosody(utt),
        "clip": r.clip("motion.h5", f"heldout-{utt}"),
    }


def fit_baselines(db: os.PathLike | str, train: Sequence[str], *, config: dict | None = None,
                  tracks_dir: os.PathLike | str | None = None):
    """Fit both baselines on the training utterances of a built database.

    Reads ``R/tracks/{utt}.h5`` (or ``{tracks_dir}/{utt}.h5``: the tracks the database was
    built from, e.g. speaker-normalised ``R/tracks_db``), ``R/phones/{utt}.parquet``,
    ``R/prosody/{utt}.h5`` and the motion model ``R/models/pca_ica.npz``.

    Returns
    -------
    (MeanPoseBaseline, RidgeBaseline)
    """
    from pathlib import Path

    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import resample_curve
    from animepipe.evaluation.baselines import MeanPoseBaseline, RidgeBaseline
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.speech.prosody import load_prosody

    if not train:
        from animepipe.errors import InputError

        raise InputError(None, "no training utterances for the baselines")
    model = MotionModel.load(Layout(db).db("model"))
    tracks, phones, feats, coeffs = [], [], [], []
    for u in train:
        f = _utt_files(db, u)
        t = Track.load(Path(tracks_dir) / f"{u}.h5" if tracks_dir else f["track"])
        tracks.append(t)
        phones.append(load_phones(f["phones"]))
        x, rate = load_prosody(f["prosody"])
        feats.append(resample_curve(x, rate_from=rate, rate_to=t.rate, n_frames=t.n_frames))
        coeffs.append({g: interp_gaps(v) for g, v in model.transform(t).items()})
    from animepipe.synthesis.params import SynthesisParams

    opts = SynthesisParams.from_config(config, whole=True).baselines.ridge
    ridge = RidgeBaseline(
        context=int(opts.context),
        stride=int(opts.stride),
        alphas=[float(a) for a in opts.alphas],
        n_folds=int(opts.n_folds),
    )
    return MeanPoseBaseline().fit(tracks, phones), ridge.fit(feats, coeffs, groups=("lips", "upper"))


def heldout_predictions(
    db: os.PathLike | str,
    heldout: Sequence[str],
    *,
    mean_pose,
    ridge,
    model=None,
    synthesized: Mapping[str, Track] | None = None,
):
    """Recorded tracks and the three methods' predictions for the held-out utterances.

    Returns
    -------
    recorded : dict utterance -> Track
    predictions : dict method -> dict utterance -> Track
        ``anime`` (``R/clips/heldout-{utt}/motion.h5`` unless given in ``synthesized``),
        ``mean_pose`` and ``ridge``.
    """
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import resample_curve
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.speech.prosody import load_prosody

    model = model or MotionModel.load(Layout(db).db("model"))
    recorded, preds = {}, {"anime": {}, "mean_pose": {}, "ridge": {}}
    for u in heldout:
        f = _utt_files(db, u)
        rec = Track.load(f["track"])
        recorded[u] = rec
        preds["anime"][u] = synthesized[u] if synthesized and u in synthesized else Track.load(f["clip"])
        preds["mean_pose"][u] = mean_pose.predict(
            load_phones(f["phones"]), n_frames=rec.n_frames, rate=rec.rate
        )
        x, rate = load_prosody(f["prosody"])
        x = resample_curve(x, rate_from=rate, rate_to=rec.rate, n_frames=rec.n_frames)
        tmpl = Track(rec.markers[:1], rec.rate, rec.names, rec.groups, rec.units, meta={"method": "ridge"})
        preds["ridge"][u] = model.inverse_transform(ridge.predict(x), template=tmpl)
    return recorded, preds


def traces_for(recorded: Track, preds: Mapping[str, Track], mouth: tuple[str, str]) -> dict[str, np.ndarray]:
    """Mouth-opening curves of one utterance: recorded and each method (for the plot)."""
    out = {"recorded": mouth_opening(recorded, mouth)}
    for m, t in preds.items():
        out[m] = mouth_opening(t, mouth)[: recorded.n_frames]
    return out
