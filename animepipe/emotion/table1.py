"""The paper's Table I harness and the RAVDESS evaluation protocols of the emotion classifier.

Table I (paper section 6): accuracy on the training set and with half of the data for training
and half for testing, for 50, 100, 500 and 1000 cepstral coefficients and the linear and RBF
kernels. RAVDESS (real actors): speaker-dependent stratified half/half and leave-one-actor-out,
for its 8 emotions and for the 4 that the paper's corpus shares (neutral, happy, sad, angry).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.atomic import atomic_path
from animepipe.audio import Audio, read_audio
from animepipe.emotion.classify import Descriptors, EmotionClassifier, describe
from animepipe.errors import InputError
from animepipe.progress import progress

#: RAVDESS emotion codes (file name field 3), in code order.
RAVDESS_EMOTIONS = {1: "neutral", 2: "calm", 3: "happy", 4: "sad", 5: "angry", 6: "fearful", 7: "disgust",
                    8: "surprised"}
#: The RAVDESS emotions that are also the paper's.
RAVDESS_PAPER4 = ("neutral", "happy", "sad", "angry")

KERNEL_NAMES = {"linear": "Linear Kernel", "rbf": "Radial Kernel"}
SETTINGS = {"training_set": "Results on the training set:",
            "half_half": "Results using half of the data for training and half for testing:"}


# --------------------------------------------------------------------------------------------
# corpora


def parse_ravdess(name: str) -> dict:
    """Fields of a RAVDESS file name ``03-01-EE-II-SS-RR-AA`` (extension ignored).

    Returns
    -------
    dict with emotion (name), intensity (1 normal, 2 strong), sentence, repetition, actor (ints).
    """
    parts = Path(name).name.split(".")[0].split("-")
    if len(parts) != 7 or not all(p.isdigit() for p in parts) or int(parts[2]) not in RAVDESS_EMOTIONS:
        raise InputError(name, "not a RAVDESS file name (03-01-EE-II-SS-RR-AA)")
    f = [int(p) for p in parts]
    return {"emotion": RAVDESS_EMOTIONS[f[2]], "intensity": f[3], "sentence": f[4], "repetition": f[5],
            "actor": f[6]}


def ravdess_table(root: str | os.PathLike, *, actors: Sequence[int] | None = None,
                  emotions: Sequence[str] | None = None) -> pd.DataFrame:
    """The RAVDESS clips under ``root`` (``Actor_NN/*.flac|wav``), one row each, sorted by name.

    Columns: path, emotion, intensity, sentence, repetition, actor.
    """
    root = Path(root)
    files = sorted(p for p in root.glob("Actor_*/*") if p.suffix.lower() in (".flac", ".wav"))
    if not files:
        raise InputError(root, "no RAVDESS clips (Actor_NN/*.flac)")
    df = pd.DataFrame([{"path": str(p), **parse_ravdess(p.name)} for p in files])
    if actors is not None:
        df = df[df["actor"].isin(list(actors))]
    if emotions is not None:
        df = df[df["emotion"].isin(list(emotions))]
    return df.reset_index(drop=True)


def load_sheet_audio(sheet: str | os.PathLike, audio_dir: str | os.PathLike, *,
                     split: str | None = None) -> tuple[list[str], list[Audio], list[str]]:
    """Utterances of a session sheet with their audio ``{audio_dir}/{utt}.wav`` and emotions.

    Parameters
    ----------
    split : {"train", "heldout"}, optional
        Only the rows of this split.

    Returns
    -------
    utterances, audios, emotions : lists, sheet order
    """
    from animepipe.capture.sheet import read_sheet

    df = read_sheet(sheet)
    if split is not None:
        df = df[df["split"] == split]
    if df.empty:
        raise InputError(sheet, f"no utterances{' in split ' + split if split else ''}")
    audios = []
    for utt in progress(list(df["utterance"]), desc="load audio", unit="clips"):
        p = Path(audio_dir) / f"{utt}.wav"
        if not p.exists():
            raise InputError(p, "audio file missing")
        audios.append(read_audio(p))
    return list(df["utterance"]), audios, list(df["emotion"])


# --------------------------------------------------------------------------------------------
# protocols


@dataclass
class Evaluation:
    """Outcome of one protocol.

    Attributes
    ----------
    accuracy : float
        Fraction of test clips classified correctly (pooled over folds).
    y_true, y_pred : list of str
        Test labels and predictions, pooled over folds.
    classes : list of str
    folds : list of dict
        Per fold: name, n_train, n_test, accuracy, best_params.
    """

    accuracy: float
    y_true: list
    y_pred: list
    classes: list
    folds: list

    def confusion(self) -> pd.DataFrame:
        return confusion_matrix(self.y_true, self.y_pred, self.classes)


def half_split(labels: Sequence, *, strata: Sequence | None = None,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Stratified half/half split: indices of the training and the test half.

    Stratified by ``strata`` (default: the labels); each stratum's odd clip goes to training.
    """
    rng = np.random.default_rng(seed)
    strata = np.asarray(labels if strata is None else strata).astype(str)
    train, test = [], []
    for s in np.unique(strata):
        idx = np.flatnonzero(strata == s)
        idx = idx[rng.permutation(idx.size)]
        k = (idx.size + 1) // 2
        train.extend(idx[:k])
        test.extend(idx[k:])
    return np.sort(np.asarray(train, dtype=np.int64)), np.sort(np.asarray(test, dtype=np.int64))


ModelFactory = Callable[[], EmotionClassifier]


def evaluate_split(make_model: ModelFactory, desc: Descriptors, labels: Sequence[str], train, test, *,
                   speakers: Sequence | None = None, classes: Sequence[str] | None = None,
                   name: str = "split") -> Evaluation:
    """Fit on ``train`` and classify ``test`` (index arrays into ``desc`` / ``labels``)."""
    labels = np.asarray(labels, dtype=object)
    spk = None if speakers is None else np.asarray(speakers, dtype=object)
    classes = list(classes) if classes is not None else _classes(labels)
    model = make_model().fit_descriptors(desc.subset(train), labels[train], classes=classes,
                                         speakers=None if spk is None else spk[train])
    pred = model.predict_descriptors(desc.subset(test), speakers=None if spk is None else spk[test])
    y = list(labels[test])
    acc = float(np.mean(np.asarray(pred, dtype=object) == np.asarray(y, dtype=object)))
    fold = {"name": name, "n_train": int(len(train)), "n_test": int(len(test)), "accuracy": acc,
            "best_params": model.best_params_}
    return Evaluation(acc, y, list(pred), classes, [fold])


def speaker_dependent(make_model: ModelFactory, desc: Descriptors, labels: Sequence[str],
                      speakers: Sequence, *, seed: int = 0) -> Evaluation:
    """Half/half split stratified by speaker and emotion: every speaker is in both halves."""
    strata = [f"{s}|{e}" for s, e in zip(speakers, labels)]
    train, test = half_split(labels, strata=strata, seed=seed)
    return evaluate_split(make_model, desc, labels, train, test, speakers=speakers, name="half")


def leave_one_speaker_out(make_model: ModelFactory, desc: Descriptors, labels: Sequence[str],
                          speakers: Sequence) -> Evaluation:
    """One fold per speaker: train on all others, test on that speaker's clips."""
    spk = np.asarray([str(s) for s in speakers], dtype=object)
    classes = _classes(np.asarray(labels, dtype=object))
    y_true, y_pred, folds = [], [], []
    for s in sorted(set(spk)):
        r = evaluate_split(make_model, desc, labels, np.flatnonzero(spk != s), np.flatnonzero(spk == s),
                           speakers=spk, classes=classes, name=str(s))
        y_true += r.y_true
        y_pred += r.y_pred
        folds += r.folds
    acc = float(np.mean(np.asarray(y_true, dtype=object) == np.asarray(y_pred, dtype=object)))
    return Evaluation(acc, y_true, y_pred, classes, folds)


def _classes(labels: np.ndarray) -> list[str]:
    from animepipe.vocab import EMOTIONS

    present = {str(x) for x in labels}
    if present <= set(EMOTIONS):
        return [e for e in EMOTIONS if e in present]
    order = list(RAVDESS_EMOTIONS.values())
    return sorted(present, key=lambda e: (order.index(e) if e in order else len(order), e))


def confusion_matrix(y_true: Sequence[str], y_pred: Sequence[str], classes: Sequence[str]) -> pd.DataFrame:
    """Counts, rows the true class, columns the predicted one (index named ``true``)."""
    pos = {c: i for i, c in enumerate(classes)}
    cm = np.zeros((len(classes), len(classes)), dtype=np.int64)
    for t, p in zip(y_true, y_pred):
        cm[pos[t], pos[p]] += 1
    return pd.DataFrame(cm, index=pd.Index(list(classes), name="true"), columns=list(classes))


# --------------------------------------------------------------------------------------------
# Table I


def table1(desc: Descriptors, labels: Sequence[str], *, n_cepstra: Sequence[int] = (50, 100, 500, 1000),
           kernels: Sequence[str] = ("linear", "rbf"), C: float = 1.0, gamma: str | float = "scale",
           seed: int = 0) -> tuple[pd.DataFrame, dict]:
    """The paper's Table I on one (single-speaker) corpus.

    Parameters
    ----------
    desc : Descriptors
        ``paper`` descriptors with at least ``max(n_cepstra)`` coefficients.
    labels : sequence of str

    Returns
    -------
    table : DataFrame
        Columns setting (training_set | half_half), kernel, n_cepstrum, accuracy, n_train, n_test.
    half : dict
        ``(kernel, n_cepstrum) -> Evaluation`` of the half/half runs (for confusion matrices).
    """
    labels = list(labels)
    everything = np.arange(len(labels))
    train, test = half_split(labels, seed=seed)
    rows, half = [], {}
    grid = [(k, n) for k in kernels for n in n_cepstra]
    for kernel, n in progress(grid, desc="table I", unit="configurations"):
        def make(kernel=kernel, n=n):
            return EmotionClassifier(kernel=kernel, n_cepstrum=n, C=C, gamma=gamma, features="paper",
                                     seed=seed)
        on_train = evaluate_split(make, desc, labels, everything, everything)
        rows.append({"setting": "training_set", "kernel": kernel, "n_cepstrum": n,
                     "accuracy": on_train.accuracy, "n_train": len(labels), "n_test": len(labels)})
        r = evaluate_split(make, desc, labels, train, test)
        half[(kernel, n)] = r
        rows.append({"setting": "half_half", "kernel": kernel, "n_cepstrum": n, "accuracy": r.accuracy,
                     "n_train": len(train), "n_test": len(test)})
    kernels = list(kernels)
    rows.sort(key=lambda r: (r["setting"] != "training_set", kernels.index(r["kernel"]), r["n_cepstrum"]))
    return pd.DataFrame(rows), half


def run_table1(audios: Sequence[Audio], labels: Sequence[str], *,
               cfg: dict) -> tuple[pd.DataFrame, Evaluation]:
    """Table I and the confusion run, configured by the config's ``classify`` section."""
    sec = cfg["classify"]
    t1 = sec["table1"]
    desc = describe(audios, features="paper", n_cepstrum=max(max(t1["n_cepstrum"]), sec["n_cepstrum"]))
    table, _ = table1(desc, labels, n_cepstra=t1["n_cepstrum"], kernels=t1["kernels"], C=sec["C"],
                         gamma=sec["gamma"], seed=cfg["seed"])
    # The confusion matrix is the configured classifier's, on Table I's half/half split.
    train, test = half_split(labels, seed=cfg["seed"])
    own = desc if sec["features"] == "paper" else describe(audios, features=sec["features"])
    return table, evaluate_split(lambda: EmotionClassifier.from_config(sec, seed=cfg["seed"]), own, labels,
                                 train, test)


# --------------------------------------------------------------------------------------------
# outputs


def write_table(df: pd.DataFrame, path: str | os.PathLike, *, index: bool = False) -> None:
    """A DataFrame as TSV, atomically (accuracies with 6 decimals)."""
    with atomic_path(path) as tmp:
        df.to_csv(tmp, sep="\t", index=index, float_format="%.6f", lineterminator="\n")


def plot_table1(table: pd.DataFrame, path: str | os.PathLike, *,
                title: str = "Table I. Emotion Classification results.") -> None:
    """A PNG laid out like the paper's Table I: two blocks of kernel rows x cepstrum columns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = sorted(table["n_cepstrum"].unique())
    kernels = [k for k in ("linear", "rbf") if k in set(table["kernel"])]
    fig, axes = plt.subplots(2, 1, figsize=(1.6 + 1.15 * len(ns), 1.2 + 0.95 * len(kernels)), dpi=150)
    for ax, (setting, caption) in zip(axes, SETTINGS.items()):
        sub = table[table["setting"] == setting]
        acc = {(k, n): a for k, n, a in zip(sub.kernel, sub.n_cepstrum, sub.accuracy)}
        cells = [[f"{100 * acc[k, n]:.2f}%" if (k, n) in acc else "" for n in ns] for k in kernels]
        ax.axis("off")
        ax.set_title(caption, loc="left", fontsize=9)
        tab = ax.table(cellText=cells, rowLabels=[KERNEL_NAMES[k] for k in kernels],
                       colLabels=[str(n) for n in ns], loc="center", cellLoc="center")
        tab.auto_set_font_size(False)
        tab.set_fontsize(9)
        tab.scale(1.0, 1.3)
        # the header cell in the paper's corner: "#cepstrum coeff."
        tab.add_cell(0, -1, width=tab[1, -1].get_width(), height=tab[0, 0].get_height(),
                     text="#cepstrum coeff.", loc="center").set_text_props(fontsize=8)
    fig.suptitle(title, y=0.02, va="bottom", fontsize=9)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": None})
    plt.close(fig)


def plot_confusion(cm: pd.DataFrame, path: str | os.PathLike, *, title: str = "") -> None:
    """A confusion matrix as a PNG (row-normalised colours, counts printed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = cm.to_numpy()
    frac = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
    k = len(cm)
    fig, ax = plt.subplots(figsize=(1.6 + 0.6 * k, 1.4 + 0.55 * k), dpi=150)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(k):
        for j in range(k):
            ax.text(j, i, str(m[i, j]), ha="center", va="center", fontsize=8,
                    color="white" if frac[i, j] > 0.6 else "black")
    ax.set_xticks(range(k), list(cm.columns), rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(k), list(cm.index), fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": None})
    plt.close(fig)


def confusion_png_path(tsv: str | os.PathLike) -> Path:
    """Where the confusion PNG goes: beside the TSV, same stem."""
    return Path(tsv).with_suffix(".png")
