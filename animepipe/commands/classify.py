"""``animepipe classify-fit``, ``classify`` and ``table1``: the SVM emotion classifier (paper section 6)."""

from __future__ import annotations

import argparse


def add_arguments_classify_fit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="workflow config (section classify)")
    p.add_argument("--sheet", required=True, help="session sheet TSV (emotion and split columns)")
    p.add_argument("--audio-dir", required=True, help="folder of {utterance}.wav (16 kHz, from clean)")
    p.add_argument("-o", "--output", required=True, help="model HDF5, e.g. R/models/svm.h5")


def run_classify_fit(args: argparse.Namespace) -> int:
    import numpy as np

    from animepipe.config import load_config
    from animepipe.emotion.classify import EmotionClassifier
    from animepipe.emotion.table1 import load_sheet_audio

    cfg = load_config(args.config)
    utts, audios, labels = load_sheet_audio(args.sheet, args.audio_dir, split="train")
    model = EmotionClassifier.from_config(cfg["classify"], seed=cfg["seed"])
    desc = model.describe(audios)
    model.fit_descriptors(desc, labels)
    pred = np.asarray(model.predict_descriptors(desc), dtype=object)
    acc = float(np.mean(pred == np.asarray(labels, dtype=object)))
    model.save(args.output)
    print(f"{args.output}: {len(utts)} training clips, classes {', '.join(model.classes_)}, "
          f"training accuracy {acc:.4f}")
    return 0


def add_arguments_classify(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", help="model HDF5 written by classify-fit")
    src.add_argument("--db", help="a built database: its classifier (models/svm.h5), checked against its "
                     "manifest")
    p.add_argument("audio", nargs="+", help="audio files (WAV / FLAC; any rate, resampled to 16 kHz)")
    p.add_argument("-o", "--output", help="write the probabilities to this TSV (default: print them)")


def run_classify(args: argparse.Namespace) -> int:
    import sys

    import pandas as pd

    from animepipe.audio import read_audio
    from animepipe.emotion.classify import EmotionClassifier
    from animepipe.emotion.table1 import write_table
    from animepipe.errors import InputError

    path = args.model
    if args.db:
        from animepipe.database.manifest import read_manifest, verify
        from animepipe.layout import Layout

        path, man = Layout(args.db).db("classifier"), read_manifest(args.db)
        if man is not None:
            if "classifier" not in man["files"]:
                raise InputError(Layout(args.db).manifest, "the database has no emotion classifier")
            verify(args.db, man)
    from animepipe.checks import speech_audio

    model = EmotionClassifier.load(path)
    rows = []
    for path in args.audio:
        audio = read_audio(path)
        speech_audio(audio.samples, path=path)  # silence has no emotion to find
        try:
            (p,) = model.predict_proba([audio])
        except InputError as exc:
            raise InputError(path, exc.message) from None
        rows.append({"file": path, "emotion": model.classes_[int(p.argmax())],
                     **{f"p_{c}": float(v) for c, v in zip(model.classes_, p)}})
    df = pd.DataFrame(rows)
    if args.output:
        write_table(df, args.output)
    else:
        df.to_csv(sys.stdout, sep="\t", index=False, float_format="%.6f", lineterminator="\n")
    return 0


def add_arguments_table1(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="workflow config (section classify)")
    p.add_argument("--sheet", required=True, help="session sheet TSV")
    p.add_argument("--audio-dir", required=True, help="folder of {utterance}.wav (16 kHz, from clean)")
    p.add_argument("-o", "--output", required=True, help="Table I as TSV")
    p.add_argument("--plot", required=True, help="Table I as PNG, laid out like the paper's")
    p.add_argument("--confusion", required=True,
                   help="confusion matrix TSV of the configured classifier on the half/half split "
                        "(a PNG with the same stem is written beside it)")


def run_table1(args: argparse.Namespace) -> int:
    from animepipe.config import load_config
    from animepipe.emotion.table1 import (
        confusion_png_path,
        load_sheet_audio,
        plot_confusion,
        plot_table1,
        run_table1,
        write_table,
    )

    cfg = load_config(args.config)
    _, audios, labels = load_sheet_audio(args.sheet, args.audio_dir)
    table, ev = run_table1(audios, labels, cfg=cfg)
    cm = ev.confusion()
    sec = cfg["classify"]
    write_table(table, args.output)
    plot_table1(table, args.plot)
    write_table(cm, args.confusion, index=True)
    what = f"{sec['kernel']} kernel, " + (f"{sec['n_cepstrum']} coefficients" if sec["features"] == "paper"
                                           else f"{sec['features']} features")
    plot_confusion(cm, confusion_png_path(args.confusion),
                   title=f"{what}: {100 * ev.accuracy:.2f}% (half/half)")
    for rec in table.to_dict("records"):
        print(f"{rec['setting']}\t{rec['kernel']}\t{rec['n_cepstrum']}\t{rec['accuracy']:.4f}")
    return 0
