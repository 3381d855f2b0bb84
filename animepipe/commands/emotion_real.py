"""``animepipe emotion-real-fit`` and ``emotion-real``: the real-speech emotion classifier."""

from __future__ import annotations

import argparse


def add_arguments_emotion_real_fit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ravdess", required=True, help="RAVDESS folder (Actor_NN/*.flac|wav), e.g. "
                                                    "../shared/data/real/ravdess16k")
    p.add_argument("--actors", default="1-12", help="training actors, a range or list (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--features", choices=("compare", "hand"), default="compare",
                   help="compare: openSMILE ComParE functionals of the speech region one file at a "
                        "time, the hand-written features for a speaker's batch (the shipped model, "
                        "default); hand: the 549 hand-written features for both (the previous model)")
    p.add_argument("--augment", type=int, default=0,
                   help="perturbed copies of each clip added to the training clips (other speed, "
                        "microphone, noise; default %(default)s: measured no better on unseen actors)")
    p.add_argument("-o", "--output", required=True,
                   help="model .npz (the shipped one is animepipe/emotion/data/real_speech.npz)")


def _actors(spec: str) -> list[int]:
    from animepipe.errors import InputError

    out: list[int] = []
    try:
        for part in spec.split(","):
            a, _, b = part.partition("-")
            out += list(range(int(a), int(b or a) + 1))
    except ValueError:
        raise InputError(None, f"--actors: not a list of actor numbers or ranges: {spec!r}") from None
    return out


def run_emotion_real_fit(args: argparse.Namespace) -> int:
    from animepipe.emotion.real import fit_ravdess, shipped_params

    if args.augment < 0:
        from animepipe.errors import InputError

        raise InputError(None, f"--augment: copies per clip must be 0 or more, not {args.augment}")
    model = fit_ravdess(args.ravdess, actors=_actors(args.actors), seed=args.seed, augment=args.augment,
                        **shipped_params(args.features))
    model.save(args.output, meta=model.meta_)
    print(f"{args.output}: {model.features} features, {len(model.meta_['files'])} RAVDESS clips, "
          f"classes {', '.join(model.classes_)}, "
          f"temperatures {model.beta_['one_file']:.3f} (one file), {model.beta_['speaker']:.3f} (speaker), "
          f"C {model.C_['one_file']:g} / {model.C_['speaker']:g}, class weights "
          f"{model.class_weight_['one_file']} / {model.class_weight_['speaker']}")
    return 0


def add_arguments_emotion_real(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", nargs="+", help="audio files (WAV / FLAC; any rate)")
    p.add_argument("--model", help="model .npz from emotion-real-fit (default: the shipped one)")
    p.add_argument("--same-speaker", action="store_true",
                   help="the files are one speaker's: normalise by their statistics (8 files or more)")


def run_emotion_real(args: argparse.Namespace) -> int:
    from animepipe.audio import read_audio
    from animepipe.emotion.real import RealSpeechClassifier, load_real_speech_classifier

    model = RealSpeechClassifier.load(args.model) if args.model else load_real_speech_classifier()
    audios = [read_audio(p) for p in args.audio]
    proba = model.predict_proba(audios, speakers=["s"] * len(audios) if args.same_speaker else None)
    print("\t".join(["file", "emotion", *(f"p_{c}" for c in model.classes_)]))
    for path, p, e in zip(args.audio, proba, model.decide(proba)):
        print("\t".join([path, e, *(f"{v:.4f}" for v in p)]))
    return 0
