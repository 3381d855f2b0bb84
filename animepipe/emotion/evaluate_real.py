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

    def figures(self, prefix: str) -> dict:
        return {prefix: round(self.accuracy(), 4), f"{prefix}_uar": round(self.uar(), 4)}


def leave_one_speaker_out_both(make: Callable[[], RealSpeechClassifier], x: np.ndarray, labels: Sequence[str],
                               speakers: Sequence, *,
                               classes: Sequence[str] | None = None) -> tuple[Pooled, Pooled]:
    """One fold per speaker, one fit per fold: (each test clip alone, the speaker's clips as one batch)."""
    labels = np.asarray([str(v) for v in labels], dtype=object)
    spk = np.asarray([str(s) for s in speakers], dtype=object)
    classes = list(classes) if classes is not None else sorted(set(labels))
    one, ada = np.zeros((len(labels), len(classes))), np.zeros((len(labels), len(classes)))
    for s in sorted(set(spk)):
        tr, te = spk != s, spk == s
        model = make().fit(x[tr], labels[tr], spk[tr], classes=classes)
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
