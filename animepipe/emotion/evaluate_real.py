"""Speaker-independent evaluation of the real-speech emotion classifier (``bench classify``).

Leave one speaker out, each test clip classified alone (``one_file``: no statistics of the
test speaker) or with the test speaker's clips as one batch (``speaker_adapted``); a second
corpus classified by a model trained without it; the expected calibration error of the pooled
probabilities; an MFCC mean/std + SVC baseline on the same folds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from animepipe.emotion.real import RealSpeechClassifier, expected_calibration_error

#: Resamples of the bootstrap intervals.
BOOTSTRAP = 2000
#: MFCC 0-19 mean and standard deviation over the speech region in ``real_features``.
MFCC_MEAN_STD = slice(240, 280)


@dataclass
class Pooled:
    """Pooled test outcome: probabilities (n, k) in ``classes`` order and true class indices (n,)."""

    proba: np.ndarray
    y: np.ndarray
    classes: list

    @property
    def pred(self) -> np.ndarray:
        return self.proba.argmax(1)

    def accuracy(self) -> float:
        return float(np.mean(self.pred == self.y))

    def uar(self) -> float:
        """Unweighted average recall: the mean over classes of the fraction of its clips found."""
        return float(np.mean([np.mean(self.pred[self.y == c] == c) for c in np.unique(self.y)]))

    def ece(self) -> float:
        return expected_calibration_error(self.proba, self.y)

    def subset(self, rows: np.ndarray) -> Pooled:
        return Pooled(self.proba[rows], self.y[rows], self.classes)

    def bootstrap(self, metric: str, *, n_boot: int = BOOTSTRAP, seed: int = 0,
                  level: float = 0.95) -> list[float]:
        """Percentile bootstrap interval of ``metric`` ("accuracy", "uar" or "ece") over the clips."""
        rng = np.random.default_rng(seed)
        n = len(self.y)
        vals = [getattr(self.subset(rng.integers(0, n, n)), metric)() for _ in range(n_boot)]
        lo, hi = np.quantile(vals, [(1 - level) / 2, (1 + level) / 2])
        return [round(float(lo), 4), round(float(hi), 4)]

    def figures(self, prefix: str, *, ci: bool = False) -> dict:
        """``prefix`` the accuracy, ``prefix_uar`` the UAR; ``ci``: their ``_ci95`` intervals too."""
        out = {prefix: round(self.accuracy(), 4), f"{prefix}_uar": round(self.uar(), 4)}
        if ci:
            out[f"{prefix}_ci95"] = self.bootstrap("accuracy")
            out[f"{prefix}_uar_ci95"] = self.bootstrap("uar")
        return out


def paired_bootstrap(a: Pooled, b: Pooled, metric: str = "accuracy", *, n_boot: int = BOOTSTRAP,
                     seed: int = 0, level: float = 0.95) -> dict:
    """``metric`` of ``a`` minus that of ``b`` on the same clips, with its percentile bootstrap interval.

    Both are resampled with the same clips, so clip difficulty cancels and the interval of the
    difference is narrower than the two intervals suggest.
    """
    if [a.classes[i] for i in a.y] != [b.classes[i] for i in b.y]:
        raise ValueError("paired_bootstrap needs the outcomes of the same clips")
    rng = np.random.default_rng(seed)
    n = len(a.y)
    diffs = []
    for _ in range(n_boot):
        rows = rng.integers(0, n, n)
        diffs.append(getattr(a.subset(rows), metric)() - getattr(b.subset(rows), metric)())
    lo, hi = np.quantile(diffs, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": round(getattr(a, metric)() - getattr(b, metric)(), 4),
            "ci95": [round(float(lo), 4), round(float(hi), 4)]}


def leave_one_speaker_out_both(make: Callable[[], RealSpeechClassifier], x: np.ndarray, labels: Sequence[str],
                               speakers: Sequence, *, classes: Sequence[str] | None = None,
                               augmented: Sequence[np.ndarray] = ()) -> tuple[Pooled, Pooled]:
    """One fold per speaker, one fit per fold: (each test clip alone, the speaker's clips as one batch).

    ``augmented``: features of perturbed copies of the clips (row i a copy of clip i), joined to
    the training clips of each fold (the test speaker's copies never).
    """
    labels = np.asarray([str(v) for v in labels], dtype=object)
    spk = np.asarray([str(s) for s in speakers], dtype=object)
    classes = list(classes) if classes is not None else sorted(set(labels))
    one, ada = np.zeros((len(labels), len(classes))), np.zeros((len(labels), len(classes)))
    for s in sorted(set(spk)):
        tr, te = spk != s, spk == s
        model = make().fit(x[tr], labels[tr], spk[tr], classes=classes, augmented=[a[tr] for a in augmented])
        one[te] = model.predict_proba_features(x[te])
        ada[te] = model.predict_proba_features(x[te], speakers=spk[te])
    y = np.array([classes.index(v) for v in labels])
    return Pooled(one, y, classes), Pooled(ada, y, classes)


def leave_one_speaker_out_real(make: Callable[[], RealSpeechClassifier], x: np.ndarray, labels: Sequence[str],
                               speakers: Sequence, *, adapted: bool = False,
                               classes: Sequence[str] | None = None) -> Pooled:
    """One fold per speaker; ``adapted``: the test speaker's clips form one batch."""
    return leave_one_speaker_out_both(make, x, labels, speakers, classes=classes)[int(adapted)]


def mfcc_baseline_lao(x: np.ndarray, labels: Sequence[str], speakers: Sequence, *, C: float = 1.0) -> Pooled:
    """MFCC mean/std + RBF SVC (z-scored, libsvm defaults), leave one speaker out, one file at a time."""
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    labels = np.asarray([str(v) for v in labels], dtype=object)
    spk = np.asarray([str(s) for s in speakers], dtype=object)
    classes = sorted(set(labels))
    y = np.array([classes.index(v) for v in labels])
    proba = np.zeros((len(y), len(classes)))
    f = x[:, MFCC_MEAN_STD]
    for s in sorted(set(spk)):
        tr, te = spk != s, spk == s
        m = make_pipeline(StandardScaler(), SVC(C=C)).fit(f[tr], y[tr])
        proba[te, m.predict(f[te])] = 1.0  # hard decisions: the baseline's accuracy only
    return Pooled(proba, y, classes)


def cross_corpus(model: RealSpeechClassifier, x: np.ndarray, labels: Sequence[str], *,
                 speakers: Sequence | None = None) -> Pooled:
    """A fitted model on another corpus (its labels must be among ``model.classes_``)."""
    proba = model.predict_proba_features(x, speakers=speakers)
    return Pooled(proba, np.array([model.classes_.index(str(v)) for v in labels]), list(model.classes_))
