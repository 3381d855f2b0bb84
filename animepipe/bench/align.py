"""``animepipe bench align``: phone boundary accuracy and speed of the forced aligner.

Two references:

- the demo corpus (simulated, ``animepipe.capture.simulate``): the TTS engine's own phoneme times,
  ``truth/{utt}.phones.tsv``; its 48 kHz WAVs are resampled to 16 kHz as the clean stage does;
- real English recordings with hand-checked phone TextGrids (praatio's bobby and mary in
  ``SHARED/alignment/praatio``, ``--shared``), IPA labels mapped to ARPAbet.

A boundary is the start of a reference segment after the first (pauses merged). Reference and
aligned phone sequences are matched by edit distance on their labels; the error of a boundary is
the start of the matched aligned segment minus the reference start. Boundaries whose segment
has no match are counted in ``*_boundaries_matched`` and left out of the error figures.

``baseline_*`` figures come from the same run without the refinements (one phone pass, no
realignment of hidden pauses, every boundary where the decoder put it).

Recognition without a transcript (``per``, ``ver``, ...; :func:`recognition_figures`): on real
English in ``--shared`` (RAVDESS actors 01-12, every ``RAVDESS_STRIDE``-th clip; GRID; LRS2;
CREMA-D) the phoneme table of ``align`` without a transcript is compared with forced alignment
of the known transcript, and on praatio's bobby and mary with their hand-labelled phones.
PER = Levenshtein distance between the phone sequences without pauses over the reference
length; VER the same after mapping phones to the synthesis's viseme classes
(:data:`animepipe.vocab.PHONE_TO_VISEME`). ``per_<corpus>``/``ver_<corpus>`` per corpus;
``phone_loop_*`` the same figures of the old phone loop (``recognizer: phones``);
``recognition_median_boundary_error_ms`` / ``recognition_within_20ms``: boundaries of the
recognised table against the forced alignment's, matched as above (where the phones agree);
``recognition_realtime_factor_cpu``: audio seconds per CPU second of recognition.

Speed: ``realtime_factor`` is audio seconds aligned per wall-clock second (decoder start-up
excluded, ``decoder_startup_s``), ``realtime_factor_cpu`` per CPU second of this process. On
a shared machine the wall figure drops with the load (``cpu_share``: CPU over wall time,
``load_average_1min`` before and after); the CPU figure does not.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.bench._util import shared_data, workdir
from animepipe.layout import capture_layout

log = logging.getLogger(__name__)

#: RAVDESS: every n-th clip of each of actors 01-12 (60 of the 720; 1: all).
RAVDESS_STRIDE = 12
RAVDESS_TEXT = {"01": "kids are talking by the door", "02": "dogs are sitting by the door"}

REAL = (("bobby", "bobby_phones.TextGrid", "Bobby ripped the ledger."),
        ("mary", "mary.TextGrid", "Mary rolled the barrel."))


def _segments(table: pd.DataFrame) -> list[tuple[str, float]]:
    """(phone, start) per segment with consecutive pauses merged."""
    out: list[tuple[str, float]] = []
    for r in table.itertuples(index=False):
        if out and r.phone == "sil" and out[-1][0] == "sil":
            continue
        out.append((r.phone, float(r.start)))
    return out


def _match(ref: list[str], hyp: list[str]) -> list[tuple[int, int]]:
    """Index pairs of an edit-distance alignment (matches and substitutions)."""
    n, m = len(ref), len(hyp)
    cost = np.zeros((n + 1, m + 1))
    cost[:, 0] = np.arange(n + 1)
    cost[0, :] = np.arange(m + 1)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost[i, j] = min(cost[i - 1, j] + 1, cost[i, j - 1] + 1,
                             cost[i - 1, j - 1] + (ref[i - 1] != hyp[j - 1]))
    pairs, i, j = [], n, m
    while i > 0 and j > 0:
        if cost[i, j] == cost[i - 1, j - 1] + (ref[i - 1] != hyp[j - 1]):
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
        elif cost[i, j] == cost[i - 1, j] + 1:
            i -= 1
        else:
            j -= 1
    return pairs[::-1]


def boundary_errors(ref: pd.DataFrame, hyp: pd.DataFrame, *,
                    labels: list | None = None) -> tuple[np.ndarray, int]:
    """Signed boundary errors in seconds (hyp - ref) and the number of reference boundaries.

    ``labels``, when given, gets the reference phone pair of each error ("R-IH").
    """
    r, h = _segments(ref), _segments(hyp)
    pairs = [(i, j) for i, j in _match([p for p, _ in r], [p for p, _ in h]) if i > 0 and j > 0]
    if labels is not None:
        labels.extend(f"{r[i - 1][0]}-{r[i][0]}" for i, _ in pairs)
    errs = [h[j][1] - r[i][1] for i, j in pairs]
    return np.asarray(errs, dtype=np.float64), max(len(r) - 1, 0)


def _figures(errs: list[np.ndarray], n_ref: int, prefix: str) -> dict:
    e = np.abs(np.concatenate(errs)) * 1000.0 if errs else np.zeros(0)
    if e.size == 0:
        return {f"{prefix}median_boundary_error_ms": None, f"{prefix}within_20ms": None}
    return {
        f"{prefix}median_boundary_error_ms": round(float(np.median(e)), 2),
        f"{prefix}within_20ms": round(float(np.mean(e <= 20.0)), 4),
        f"{prefix}mean_boundary_error_ms": round(float(np.mean(e)), 2),
        f"{prefix}bias_ms": round(float(np.median(np.concatenate(errs)) * 1000.0), 2),
        f"{prefix}boundaries": int(e.size),
        f"{prefix}boundaries_matched": round(e.size / max(n_ref, 1), 4),
    }


def _read_truth(path: Path, utterance: str, duration: float) -> pd.DataFrame:
    """The simulator's ``{utt}.phones.tsv`` (columns phone, start, end, ...) as a phoneme table."""
    from animepipe.speech.align import _finish
    from animepipe.vocab import normalize_phone

    df = pd.read_csv(path, sep="\t")
    cols = {c.lower(): c for c in df.columns}
    if not {"phone", "start", "end"} <= set(cols):
        df = pd.read_csv(path, sep="\t", header=None)
        cols = {"phone": df.columns[0], "start": df.columns[1], "end": df.columns[2]}
    rows = [[normalize_phone(str(p)), float(s), float(e), "", -1]
            for p, s, e in zip(df[cols["phone"]], df[cols["start"]], df[cols["end"]])]
    return _finish(rows, duration=duration, utterance=utterance, edge=0.0)


def _demo(args: argparse.Namespace, cfg: dict, wd: Path, timing: dict, *, prefix: str = "") -> dict:
    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.speech.align import align

    cap = wd / "capture"
    preset = "tiny" if args.quick else "demo"
    if not Path(capture_layout(cap).capture_sheet()).exists():
        from animepipe.capture.simulate import simulate_session

        log.info("simulating the %s corpus into %s", preset, cap)
        simulate_session(cap, preset=preset, seed=int(cfg.get("seed", 2005)))
    sheet = read_sheet(capture_layout(cap).capture_sheet())
    errs, n_ref, failed = [], 0, []
    for row in sheet.itertuples(index=False):
        utt = row.utterance
        audio = read_audio(capture_layout(cap).capture_wav(utt)).mono().resample(16000)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            hyp = align(audio, row.transcript, utterance=utt, config=cfg)
        except Exception as exc:  # report, and go on with the rest
            failed.append(f"{utt}: {exc}")
            continue
        timing["wall"] += time.perf_counter() - t0
        timing["cpu"] += time.process_time() - c0
        timing["audio"] += audio.duration
        ref = _read_truth(capture_layout(cap).truth(utt, "phones.tsv"), utt, audio.duration)
        e, n = boundary_errors(ref, hyp)
        errs.append(e)
        n_ref += n
    out = _figures(errs, n_ref, prefix)
    out[f"{prefix}utterances"] = len(sheet) - len(failed)
    out[f"{prefix}failed"] = failed
    return out


def _real(cfg: dict, timing: dict, *, shared: str | None, prefix: str = "real_") -> dict:
    from animepipe.audio import read_audio
    from animepipe.speech.align import align, table_from_textgrid

    data = shared_data(shared)
    folder = data / "alignment" / "praatio" if data else None
    if folder is None or not (folder / "mary.wav").exists():
        return {"real_note": "praatio recordings not found"}
    errs, n_ref, misses = [], 0, []
    for name, tg, text in REAL:
        audio = read_audio(folder / f"{name}.wav").mono().resample(16000)
        t0, c0 = time.perf_counter(), time.process_time()
        hyp = align(audio, text, utterance=name, config=cfg)
        timing["wall"] += time.perf_counter() - t0
        timing["cpu"] += time.process_time() - c0
        timing["audio"] += audio.duration
        ref = table_from_textgrid(folder / tg, utterance=name, duration=audio.duration)
        labels: list[str] = []
        e, n = boundary_errors(ref, hyp, labels=labels)
        misses += [f"{name} {lab} {x * 1000.0:+.1f} ms" for lab, x in zip(labels, e) if abs(x) > 0.020]
        errs.append(e)
        n_ref += n
    # with 27 boundaries one boundary is 3.7 points of the share: name the ones beyond 20 ms
    return {**_figures(errs, n_ref, prefix), f"{prefix}misses": misses}


def edit_distance(ref: list, hyp: list) -> int:
    """Levenshtein distance (substitutions, insertions, deletions of one cost each)."""
    d = np.arange(len(hyp) + 1)
    h = np.asarray(hyp, dtype=object)
    for i, r in enumerate(ref, 1):
        prev = d.copy()
        d[0] = i
        sub = prev[:-1] + (h != r)
        for j in range(1, len(hyp) + 1):
            d[j] = min(prev[j] + 1, d[j - 1] + 1, sub[j - 1])
    return int(d[-1])


def _speech(table: pd.DataFrame) -> list[str]:
    return [p for p in table["phone"] if p != "sil"]


def recognition_clips(data: Path, *, stride: int = RAVDESS_STRIDE) -> list[tuple[str, Path, str]]:
    """(corpus, audio or video file, transcript) of the real English clips in ``data``."""
    real = data / "real"
    out = []
    stride = max(1, int(stride))
    for a, actor in enumerate(sorted((real / "ravdess16k").glob("Actor_*"))):
        # the k-th actor's clips k, k + stride, ...: a plain stride over the sorted names would
        # take the same emotion, sentence and repetition from every actor
        for f in sorted(actor.glob("*.flac"))[a % stride::stride]:
            out.append(("ravdess", f, RAVDESS_TEXT[f.stem.split("-")[4]]))
    tsv = real / "grid" / "transcripts.tsv"
    if tsv.exists():
        for line in tsv.read_text().splitlines()[1:]:
            clip, text = line.split("\t")
            if (real / "grid" / f"{clip}.mpg").exists():
                out.append(("grid", real / "grid" / f"{clip}.mpg", text))
    for f in sorted((real / "lrs2").glob("*.txt")):
        text = next((ln.split(":", 1)[1] for ln in f.read_text().splitlines() if ln.startswith("Text:")), "")
        if f.with_suffix(".mp4").exists() and text.strip():
            out.append(("lrs2", f.with_suffix(".mp4"), text.strip()))
    tsv = real / "cremad" / "transcripts.tsv"
    if tsv.exists():
        texts = dict(ln.split("\t") for ln in tsv.read_text().splitlines()[1:])
        for f in sorted((real / "cremad").glob("*.flv")):
            out.append(("cremad", f, texts[f.stem.split("_")[1]]))
    return out


def _clip_audio(path: Path):
    from animepipe.audio import read_audio
    from animepipe.io.video import _read_audio_stream

    if path.suffix.lower() in {".wav", ".flac", ".ogg"}:
        return read_audio(path).mono().resample(16000)
    return _read_audio_stream(path, rate=16000)[0]


def recognition_figures(cfg: dict, data: Path, *, stride: int = RAVDESS_STRIDE,
                        recognizers: tuple[str, ...] = ("words", "phones")) -> dict:
    """PER, VER, boundary and speed figures of recognition without a transcript (module docstring)."""
    from animepipe.speech.align import align, table_from_textgrid
    from animepipe.vocab import PHONE_TO_VISEME

    clips = recognition_clips(data, stride=stride)
    folder = data / "alignment" / "praatio"
    refs = []  # (corpus, audio, reference table)
    for corpus, path, text in clips:
        audio = _clip_audio(path)
        try:
            refs.append((corpus, audio, align(audio, text, utterance=path.stem, config=cfg)))
        except Exception as exc:  # a clip the aligner cannot align is no reference
            log.warning("%s: no reference alignment (%s)", path, exc)
    for name, tg, _text in REAL:
        if (folder / f"{name}.wav").exists():
            audio = _clip_audio(folder / f"{name}.wav")
            refs.append(("praatio", audio, table_from_textgrid(folder / tg, duration=audio.duration)))
    out: dict = {"recognition_clips": len(refs), "recognition_ravdess_stride": int(stride)}
    for rec in recognizers:
        prefix = "" if rec == "words" else "phone_loop_"
        rcfg = {**cfg, "align": {**cfg.get("align", {}), "recognizer": rec}}
        sums: dict[str, np.ndarray] = {}
        errs, n_ref, cpu, secs, fell_back = [], 0, 0.0, 0.0, 0
        quiet = logging.getLogger("animepipe.speech.recognize")
        level = quiet.level
        quiet.setLevel(logging.ERROR)  # not one "lower quality" warning per clip
        try:
            for corpus, audio, ref in refs:
                c0 = time.process_time()
                hyp = align(audio, None, config=rcfg)
                cpu += time.process_time() - c0
                secs += audio.duration
                fell_back += hyp.attrs.get("recognizer") != rec
                r, h = _speech(ref), _speech(hyp)
                rv, hv = [PHONE_TO_VISEME[p] for p in r], [PHONE_TO_VISEME[p] for p in h]
                s = sums.setdefault(corpus, np.zeros(3))
                s += [len(r), edit_distance(r, h), edit_distance(rv, hv)]
                if corpus != "praatio":
                    e, n = boundary_errors(ref, hyp)
                    errs.append(e)
                    n_ref += n
        finally:
            quiet.setLevel(level)
        total = sum(sums.values())
        out[f"{prefix}per"] = round(float(total[1] / total[0]), 4)
        out[f"{prefix}ver"] = round(float(total[2] / total[0]), 4)
        for corpus, s in sums.items():
            out[f"{prefix}per_{corpus}"] = round(float(s[1] / s[0]), 4)
            out[f"{prefix}ver_{corpus}"] = round(float(s[2] / s[0]), 4)
        fig = _figures(errs, n_ref, f"{prefix}recognition_")
        out.update({k: v for k, v in fig.items() if not k.endswith("bias_ms")})
        out[f"{prefix}recognition_realtime_factor_cpu"] = round(secs / cpu, 2) if cpu else None
        out[f"{prefix}recognition_fallbacks"] = int(fell_back)
    return out


def run(args: argparse.Namespace) -> dict:
    from animepipe.config import load_config
    from animepipe.speech.align import decoder

    cfg = load_config(args.config)
    load0 = _load_average()
    t0 = time.perf_counter()
    decoder(cfg)
    import scipy.signal  # noqa: F401  (the refinements' filters: a one-off cost, not per utterance)

    startup = time.perf_counter() - t0
    timing = {"wall": 0.0, "cpu": 0.0, "audio": 0.0}
    out: dict = {}
    with workdir(args.workdir) as wd:
        try:
            out.update(_demo(args, cfg, Path(wd), timing))
        except Exception as exc:  # the simulator may be missing; the real figures still count
            log.warning("demo corpus unavailable: %s", exc)
            out.update({"median_boundary_error_ms": None, "within_20ms": None,
                        "mean_boundary_error_ms": None, "demo_error": f"{type(exc).__name__}: {exc}"})
        out.update(_real(cfg, timing, shared=args.shared))
        # baseline in the same run: the decoder's own frame times, no sub-frame refinement
        base = {**cfg, "align": {**cfg.get("align", {}), "sub_frame_shifts": 1, "refine_pauses": False,
                                 "refine_landmarks": False, "min_hidden_pause_ms": 0.0}}
        spare = {"wall": 0.0, "cpu": 0.0, "audio": 0.0}
        try:
            b = _demo(args, base, Path(wd), spare, prefix="baseline_")
            out.update({k: v for k, v in b.items() if k.endswith(("_ms", "within_20ms"))})
        except Exception as exc:  # as above
            log.warning("demo corpus unavailable for the baseline: %s", exc)
        out.update({k: v for k, v in _real(base, spare, shared=args.shared, prefix="baseline_real_").items()
                    if k.endswith(("_ms", "within_20ms", "misses"))})
        out["baseline_realtime_factor_cpu"] = (round(spare["audio"] / spare["cpu"], 2)
                                               if spare["cpu"] else None)
    data = _shared(args)
    if data is not None and (data / "real").is_dir():
        out.update(recognition_figures(cfg, data, stride=60 if args.quick else RAVDESS_STRIDE))
    else:
        out["recognition_note"] = "real English clips not found (--shared)"
    # wall-clock figure (what a user waits for), and per CPU second (independent of other
    # processes competing for the cores: the one to compare between runs on a shared machine).
    # cpu_share < 1 and the load averages show how much the wall figure was slowed by them.
    out["realtime_factor"] = round(timing["audio"] / timing["wall"], 2) if timing["wall"] else None
    out["realtime_factor_cpu"] = round(timing["audio"] / timing["cpu"], 2) if timing["cpu"] else None
    out["cpu_share"] = round(timing["cpu"] / timing["wall"], 3) if timing["wall"] else None
    out["load_average_1min"] = [load0, _load_average()]
    out["cpu_cores"] = os.cpu_count()
    out["audio_seconds"] = round(timing["audio"], 2)
    out["decoder_startup_s"] = round(startup, 3)
    return out


def _shared(args: argparse.Namespace) -> Path | None:
    """The ``--shared`` folder (default ``../shared/data``) when it exists."""
    p = getattr(args, "shared", None)
    p = Path(p) if p else shared_data()
    return p if p is not None and p.is_dir() else None


def _load_average() -> float | None:
    """The machine's 1-minute load average (None where the OS has none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None
