"""``animepipe track-video`` (one clip to a capture) and ``animepipe video-corpus`` (a folder of clips)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments_track_video(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", metavar="VIDEO", help="talking-face clip (mp4, flv, mpg, ...)")
    p.add_argument("--config", help="config YAML (its video: section); default: built-in settings")
    p.add_argument("--c3d", help="output: C3D of the virtual markers (world, mm) with the audio channel")
    p.add_argument("--wav", help="output: the clip's audio, mono 16-bit WAV")
    p.add_argument("--landmarks", help="output (or cache, when it exists): face-mesh landmarks NPZ")


def run_track_video(args: argparse.Namespace) -> int:
    import shutil
    import tempfile

    from animepipe.atomic import atomic_path
    from animepipe.capture.video.corpus import Clip, build_capture, clip_landmarks
    from animepipe.errors import InputError
    from animepipe.layout import Layout

    cfg = _config(args.config)
    if not (args.c3d or args.wav or args.landmarks):
        raise InputError(args.video, "nothing to write: give --c3d, --wav and/or --landmarks")
    if not (args.c3d or args.wav):
        clip_landmarks(args.video, cache=args.landmarks, config=cfg)
        print(f"tracked {args.video} -> {args.landmarks}")
        return 0
    stem = Path(args.c3d or args.wav).stem
    clip = Clip(path=Path(args.video), utterance=stem, sentence=stem, transcript="-", emotion="neutral",
                speaker=stem)
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "landmarks" / f"{stem}.npz"
        cache.parent.mkdir()
        if args.landmarks and Path(args.landmarks).exists():
            shutil.copyfile(args.landmarks, cache)
        scratch = Layout(tmp)
        build_capture([clip], scratch.capture, config=cfg, cache_dir=cache.parent)
        outputs = [(args.c3d, ".c3d", scratch.capture_c3d(stem)),
                   (args.wav, ".wav", scratch.capture_wav(stem))]
        for arg, ext, made in outputs:
            if arg:
                with atomic_path(arg, suffix=ext) as dst:
                    shutil.copyfile(made, dst)
        if args.landmarks and not Path(args.landmarks).exists():
            with atomic_path(args.landmarks, suffix=".npz") as dst:
                shutil.copyfile(cache, dst)
    print(f"tracked {args.video} -> {', '.join(a for a, _, _ in outputs if a)}")
    return 0


def add_arguments_video_corpus(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", metavar="FOLDER", help="folder of clips with transcripts beside them")
    p.add_argument("-o", "--output", required=True, help="output capture folder (sessions.tsv, C3D, WAV)")
    p.add_argument("--config", help="config YAML (its video: section)")
    p.add_argument("--cache", help="folder caching the tracked landmarks ({utt}.npz), outside --output")


def run_video_corpus(args: argparse.Namespace) -> int:
    from animepipe.capture.video.corpus import build_capture, discover_clips
    from animepipe.layout import Layout

    cfg = _config(args.config)
    clips = discover_clips(args.folder, config=cfg)
    sheet = build_capture(clips, args.output, config=cfg, cache_dir=args.cache)
    print(f"{len(sheet)} clips -> {Layout('', capture_folder=args.output).capture_sheet()}")
    return 0


def _config(path: str | None) -> dict | None:
    if not path:
        return None
    from animepipe.config import load_config

    return load_config(path)
