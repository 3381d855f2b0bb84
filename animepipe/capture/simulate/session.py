"""One simulated capture session: every utterance's speech, motion, defects and files.

Layout of the output folder (``data_schemas/capture.md``)::

    sessions.tsv                 the session sheet
    {utt}.c3d                    observed markers (mm, 120 Hz, world, NaN gaps) + AUDIO analog (48 kHz)
    {utt}.wav                    the same audio, 16-bit 48 kHz
    truth/{utt}.h5               clean markers in world coordinates, head = true head transform,
                                 meta = the injected defects
    truth/{utt}.head.h5          clean markers in head coordinates (same head transform)
    truth/{utt}.phones.tsv       espeak's phone times (ARPAbet)
    face/face.obj, face/face_markers.json, face/rest.h5
    demo/clips.tsv, demo/{clip}.wav   novel sentences (16 kHz) for batch synthesis
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from animepipe.atomic import atomic_dir, atomic_path, write_text
from animepipe.audio import Audio
from animepipe.capture.simulate import articulation as art
from animepipe.capture.simulate import defects, tts
from animepipe.capture.simulate.corpus import demo_clips, plan_rows
from animepipe.capture.simulate.face import FaceModel, build_face, obj_text
from animepipe.layout import Layout
from animepipe.progress import progress
from animepipe.track import Track
from animepipe.vocab import EMOTIONS

log = logging.getLogger(__name__)

RATE = 120.0          # marker frame rate, Hz
AUDIO_RATE = 48000    # capture audio, Hz (a whole multiple of RATE)
CLIP_RATE = 16000     # demo clips, Hz
NOISE_FLOOR_DB = -62.0


def stable_seed(seed: int, *keys: str) -> np.random.SeedSequence:
    """A seed sequence from the session seed and string keys (SHA-256, not Python's hash())."""
    digest = hashlib.sha256("|".join([str(int(seed)), *keys]).encode()).digest()
    return np.random.SeedSequence([int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)])


def _pcm16(x: np.ndarray) -> np.ndarray:
    return np.clip(np.round(x * 32768.0), -32768, 32767).astype(np.int16)


def write_pcm16(path: str | os.PathLike, pcm: np.ndarray, rate: int) -> None:
    """Write int16 samples as a 16-bit WAV, atomically (exact: no float rescaling)."""
    import soundfile as sf

    with atomic_path(path) as tmp:
        sf.write(os.fspath(tmp), pcm, int(rate), subtype="PCM_16", format="WAV")


def frame_energy(samples: np.ndarray, per_frame: int, n_frames: int) -> np.ndarray:
    """Speech energy per frame, 0 (silence) .. 1 (loud), from RMS in dB."""
    x = samples[: n_frames * per_frame].reshape(n_frames, per_frame).astype(np.float64)
    db = 10 * np.log10(np.mean(x * x, axis=1) + 1e-12)
    return np.clip((db + 55.0) / 40.0, 0.0, 1.0)


#: simulated speakers of a calibrated session (each utterance is one of them, by its id)
N_SPEAKERS = 8


def speaker_of(utt: str, *, seed: int, table: dict) -> tuple[int, object]:
    """(index, traits) of the simulated speaker saying ``utt`` in a calibrated session: the
    speaker by the utterance id, its traits drawn (seeded) from the real tracks' spread."""
    from animepipe.capture.simulate.calibrate import SpeakerTraits, draw_speaker

    k = int(np.random.default_rng(stable_seed(seed, "speaker-of", utt)).integers(N_SPEAKERS))
    if table.get("speaker_variety", True) is False:  # the calibrated motion, one speaker
        return 0, SpeakerTraits()
    return k, draw_speaker(table, np.random.default_rng(stable_seed(seed, "speaker", str(k))))


def render_utterance(row: dict, *, seed: int, face: FaceModel, articulation: dict | None = None) -> dict:
    """Simulate one utterance in memory.

    ``articulation``: a calibration table (:mod:`animepipe.capture.simulate.calibrate`): the
    calibrated articulation, and the utterance said by one of :data:`N_SPEAKERS` simulated
    speakers whose jaw amplitude, speaking rate and lip asymmetry come from the spread of the
    real tracks. None: the hand-set articulation, one speaker.

    Returns
    -------
    dict with ``pcm`` (int16 audio at AUDIO_RATE, n_frames * 400 samples), ``phones`` (rows),
    ``head_markers`` (n_frames, n_markers, 3) clean, head coordinates; ``head`` (n_frames, 4, 4);
    ``world`` clean world markers; ``observed`` with defects; ``meta`` (dict).
    """
    utt, emotion = row["utterance"], row["emotion"]
    rng = np.random.default_rng(stable_seed(seed, "utterance", utt))
    prosody = tts.take_prosody(emotion, rng)
    traits = None
    if articulation is not None:
        spk, traits = speaker_of(utt, seed=seed, table=articulation)
        prosody = dataclasses.replace(prosody, rate_wpm=int(round(prosody.rate_wpm * traits.rate)))
    speech, events = tts.speak(row["transcript"], prosody, rate=None)
    # voice quality at espeak's own rate (fewer samples), then up to the capture rate
    voiced = tts.voice_quality(speech.samples, speech.rate, emotion, rng)
    audio = Audio(voiced, speech.rate).resample(AUDIO_RATE)
    lead = float(rng.uniform(0.2, 0.35))
    tail = float(rng.uniform(0.25, 0.4))
    per_frame = int(AUDIO_RATE // RATE)
    n_frames = int(np.ceil((lead + audio.duration + tail) * RATE))
    n_samples = n_frames * per_frame
    x = np.zeros(n_samples, dtype=np.float64)
    k0 = int(round(lead * AUDIO_RATE))
    x[k0:k0 + audio.samples.shape[0]] = audio.samples
    x += rng.normal(size=n_samples) * 10 ** (NOISE_FLOOR_DB / 20)
    pcm = _pcm16(x)
    duration = n_samples / AUDIO_RATE
    phones = tts.phone_segments(events, offset=k0 / AUDIO_RATE, end=duration)
    phones = tts.include_closures(phones, x, AUDIO_RATE)
    segs = tts.segments_of(phones)
    times = np.arange(n_frames) / RATE
    energy = frame_energy(pcm.astype(np.float64) / 32768.0, per_frame, n_frames)

    style = art.STYLES[emotion]
    intensity = float(rng.uniform(0.8, 1.2))
    amplitude = float(rng.uniform(0.9, 1.1))
    controls = art.articulate(segs, times, style=style, rng=rng,
                              amplitude=amplitude * (traits.amplitude if traits else 1.0),
                              lead=float(rng.uniform(0.01, 0.04)), calibration=articulation)
    for name, curve in art.expression(segs, times, emotion=emotion, style=style, intensity=intensity,
                                      rng=rng, rate=RATE).items():
        controls[name] = controls.get(name, 0.0) + curve
    blink, blink_times = art.blinks(times, style=style, rng=rng)
    controls["blink"] = np.clip(controls.get("blink", 0.0) + blink, 0.0, 1.0)
    head_markers = face.deform(controls)
    if traits is not None:
        head_markers = art.apply_asymmetry(head_markers, face.marker_rest, names=face.marker_names,
                                           lips=face.groups["lips"], asymmetry=traits.asymmetry)
    head = art.head_motion(segs, times, energy, emotion=emotion, style=style, rng=rng, rate=RATE)
    world = np.matmul(head_markers, head[:, :3, :3].transpose(0, 2, 1)) + head[:, None, :3, 3]
    observed, record = defects.inject(world, names=face.marker_names, groups=face.groups,
                                      rest=face.marker_rest, rate=RATE, rng=rng)
    meta = {"utterance": utt, "sentence": row["sentence"], "transcript": row["transcript"],
            "emotion": emotion, "take": int(row["take"]), "split": row["split"], "seed": int(seed),
            "prosody": prosody.__dict__, "expression_intensity": round(intensity, 4),
            "jaw_amplitude": round(amplitude, 4), "blinks": [round(t, 4) for t in blink_times],
            "speech_start": round(k0 / AUDIO_RATE, 6), **record}
    if traits is not None:
        meta["articulation"] = "calibrated"
        meta["speaker"] = {"index": spk, **{k: round(v, 4) for k, v in dataclasses.asdict(traits).items()}}
    return {"pcm": pcm, "phones": phones, "head_markers": head_markers, "head": head, "world": world,
            "observed": observed, "meta": meta, "n_frames": n_frames}


def phones_tsv(utt: str, phones: list[tuple]) -> str:
    lines = ["utterance\tindex\tphone\tstart\tend\tword"]
    for i, (ph, s, e, _st, w) in enumerate(phones):
        lines.append(f"{utt}\t{i}\t{ph}\t{s:.6f}\t{e:.6f}\t{w}")
    return "\n".join(lines) + "\n"


def write_utterance(row: dict, *, seed: int, outdir: str | os.PathLike,
                    articulation: dict | None = None) -> tuple[str, float]:
    """Simulate one utterance and write its files into ``outdir``; returns (utt, seconds of audio)."""
    from animepipe.io.c3d import write_c3d

    out = Path(outdir)
    face = build_face()
    sim = render_utterance(row, seed=seed, face=face, articulation=articulation)
    utt = row["utterance"]
    names, groups = face.marker_names, face.groups
    audio = Audio(sim["pcm"].astype(np.float32) / 32768.0, AUDIO_RATE)
    observed = Track(sim["observed"], RATE, names, groups=groups, meta={"utterance": utt})
    at = Layout(out, capture_folder=out)
    write_c3d(at.capture_c3d(utt), observed, audio=audio)
    write_pcm16(at.capture_wav(utt), sim["pcm"], AUDIO_RATE)
    meta = dict(sim["meta"])
    Track(sim["world"], RATE, names, groups=groups, head=sim["head"],
          meta={**meta, "coordinates": "world"}).save(at.truth(utt))
    Track(sim["head_markers"], RATE, names, groups=groups, head=sim["head"],
          meta={"utterance": utt, "coordinates": "head", "emotion": row["emotion"]}).save(
        at.truth(utt, "head.h5"))
    write_text(at.truth(utt, "phones.tsv"), phones_tsv(utt, sim["phones"]))
    return utt, sim["n_frames"] / RATE


def _worker(args: tuple) -> tuple[str, float]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    row, seed, outdir, articulation = args
    return write_utterance(row, seed=seed, outdir=outdir, articulation=articulation)


def write_face(outdir: str | os.PathLike, face: FaceModel) -> None:
    """face/face.obj, face/face_markers.json and face/rest.h5."""
    at = Layout(outdir, capture_folder=outdir)
    write_text(at.face("face.obj"), obj_text(face))
    binding = {"units": "mm", "coordinates": "head (x subject's left, y up, z forward)",
               "markers": {n: int(v) for n, v in zip(face.marker_names, face.marker_vertex)},
               "groups": face.groups,
               "vertex_regions": {k: [int(i) for i in v] for k, v in face.regions.items()}}
    write_text(at.face("face_markers.json"), json.dumps(binding, indent=1) + "\n")
    Track(face.marker_rest[None], RATE, face.marker_names, groups=face.groups,
          meta={"what": "marker rest positions (neutral face), head coordinates"}).save(at.face("rest.h5"))


def write_demo_clips(outdir: str | os.PathLike, *, preset: str, seed: int) -> None:
    """demo/clips.tsv + demo/{clip}.wav (16 kHz): novel sentences in chosen emotions."""
    at = Layout(outdir, capture_folder=outdir)
    lines = ["clip\taudio\ttranscript\temotion\tintensity"]
    for clip, emotion, text in demo_clips(preset):
        rng = np.random.default_rng(stable_seed(seed, "clip", clip))
        audio, _ = tts.speak(text, tts.take_prosody(emotion, rng), rate=CLIP_RATE)
        pad = np.zeros(int(0.3 * CLIP_RATE))
        x = np.concatenate([pad, tts.voice_quality(audio.samples, CLIP_RATE, emotion, rng), pad])
        x = x + rng.normal(size=x.shape[0]) * 10 ** (NOISE_FLOOR_DB / 20)
        write_pcm16(at.demo(f"{clip}.wav"), _pcm16(x), CLIP_RATE)
        lines.append(f"{clip}\t{clip}.wav\t{text}\t{emotion}\t1.0")
    write_text(at.demo("clips.tsv"), "\n".join(lines) + "\n")


def sheet_tsv(rows: list[dict]) -> str:
    cols = ["utterance", "sentence", "transcript", "emotion", "take", "split"]
    return "\n".join(["\t".join(cols)] + ["\t".join(str(r[c]) for c in cols) for r in rows]) + "\n"


def simulate_session(outdir: str | os.PathLike, *, preset: str, seed: int, threads: int = 1,
                     limit: int | None = None, articulation: str | dict = "hand",
                     only: list[str] | None = None, speaker_variety: bool = False) -> dict:
    """Write the whole session of ``preset`` into ``outdir`` (replaced atomically).

    Parameters
    ----------
    outdir : path-like
    preset : {"tiny", "demo", "paper"}
    seed : int
    threads : int
        Worker processes (libespeak-ng is not re-entrant, so parallelism is by process).
    limit : int, optional
        Only the first ``limit`` utterances of the plan (benchmark subsets).
    articulation : {"hand", "calibrated"} or dict
        ``hand``: the hand-set articulation; ``calibrated``: the committed table fitted on
        tracked real faces (``capture/simulate/data/articulation.json``); a dict: that table.
    only : list of str, optional
        Only these utterances of the plan (benchmark subsets; unknown ids are an error).
    speaker_variety : bool
        With ``articulation="calibrated"``: the utterances said by :data:`N_SPEAKERS` simulated
        speakers drawn from the real tracks' spread (False: one speaker, the table's mean).
        A table passed as a dict says it itself (``speaker_variety``, default true).

    Returns
    -------
    dict
        utterances, minutes (of audio), markers, seconds (wall clock).
    """
    t0 = time.perf_counter()
    if isinstance(articulation, str):
        if articulation not in ("hand", "calibrated"):
            raise ValueError(f"unknown articulation {articulation!r}; known: hand, calibrated")
        if articulation == "calibrated":
            from animepipe.capture.simulate.calibrate import load_table

            articulation = {**load_table(), "speaker_variety": bool(speaker_variety)}
        else:
            articulation = None
    rows = plan_rows(preset)
    if only is not None:
        unknown = sorted(set(only) - {r["utterance"] for r in rows})
        if unknown:
            raise ValueError(f"utterances not in preset {preset!r}: {', '.join(unknown[:5])}")
        rows = [r for r in rows if r["utterance"] in set(only)]
    if limit is not None:
        rows = rows[:limit]
    missing = sorted(set(EMOTIONS) - {r["emotion"] for r in rows})
    if missing and limit is None and only is None:
        raise ValueError(f"preset {preset!r} lacks emotions {missing}")
    face = build_face()
    with atomic_dir(outdir) as tmp:
        jobs = [(r, int(seed), os.fspath(tmp), articulation) for r in rows]
        if threads > 1 and len(jobs) > 1:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(min(threads, len(jobs))) as pool:
                done = list(progress(pool.imap(_worker, jobs, chunksize=max(1, len(jobs) // (8 * threads))),
                                     desc="simulate", total=len(jobs), unit="utterances"))
        else:
            done = [_worker(j) for j in progress(jobs, desc="simulate", unit="utterances")]
        seconds = sum(d for _, d in done)
        write_face(tmp, face)
        write_demo_clips(tmp, preset=preset, seed=seed)
        write_text(Layout(tmp, capture_folder=tmp).capture_sheet(), sheet_tsv(rows))
    summary = {"utterances": len(rows), "minutes": round(seconds / 60.0, 3),
               "markers": len(face.marker_names), "seconds": round(time.perf_counter() - t0, 3)}
    log.info("simulated %s", summary)
    return summary
