# Shared definitions: the capture session (utterances, splits) and the final targets.
# Rule files use: R (results folder) and L (its Layout, animepipe.layout: every results path),
# CFG_PATH, CAPTURE (folder with sessions.tsv, C3D, WAV), SHEET, UTTS (all utterances), TRAIN,
# HELDOUT, and the helpers below.

import json
import re
import shlex

import pandas as pd


def _session_table():
    """The session sheet as a DataFrame, known before any job runs."""
    cap = config["capture"]
    if cap["source"] == "simulate":
        from animepipe.capture.simulate import plan

        return plan(preset=cap["preset"], seed=config["seed"])
    from animepipe.capture.sheet import session_rows

    # a bad row, or one whose files are missing, is reported here and left out: the rest builds
    sheet = L.capture_sheet(capture=cap["folder"])
    df = session_rows(sheet)
    validate(df, "../../data_schemas/sessions.schema.yaml")
    return df


SESSION = _session_table()
CAPTURE = L.capture if config["capture"]["source"] == "simulate" else config["capture"]["folder"]
SHEET = L.capture_sheet(capture=CAPTURE)
UTTS = list(SESSION["utterance"])
TRAIN = list(SESSION.loc[SESSION["split"] == "train", "utterance"])
HELDOUT = list(SESSION.loc[SESSION["split"] == "heldout", "utterance"])
TRANSCRIPT = dict(zip(SESSION["utterance"], SESSION["transcript"]))
EMOTION = dict(zip(SESSION["utterance"], SESSION["emotion"]))


#: the software environment of every rule (for --use-conda; `make` uses .venv)
ENV = "../envs/animepipe.yaml"


wildcard_constraints:
    # only the session's utterances (so that e.g. qc/qc.tsv is never read as an utterance's QC row)
    utt="|".join(re.escape(u) for u in UTTS),
    clip=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


_TARGETS = []


def add_targets(*paths):
    """Rule files register what `rule all` builds."""
    _TARGETS.extend(paths)


def all_targets(wildcards=None):
    return _TARGETS


def settings(*sections):
    """The named config sections as one JSON string: a rule's params, so that changing them
    re-runs the rule (and what depends on it), and nothing else."""
    return json.dumps({k: config[k] for k in sections}, sort_keys=True)


def option_args(input, keys):
    """``--key 'path'`` for each named input in ``keys`` (shell-quoted)."""
    return " ".join(f"--{k} {shlex.quote(str(input[k]))}" for k in keys)


def align_inputs(wildcards):
    """The alignment job's inputs: the utterance's audio and track, and an external TextGrid."""
    inputs = {
        "audio": L.audio(wildcards.utt),
        "track": L.track(wildcards.utt),
    }
    if config["align"].get("source", "pocketsphinx") == "textgrid":
        inputs["textgrid"] = f"{config['align']['textgrid_dir']}/{wildcards.utt}.TextGrid"
    return inputs


def clip_audio(clip):
    """The audio a clip was synthesized from: a held-out utterance's or a batch row's."""
    if clip.startswith("heldout-"):
        return L.audio(clip.removeprefix("heldout-"))
    return BATCH_AUDIO[clip]


def database_tracks_dir():
    """The folder of the training tracks the database stages (decompose, graph, baselines) learn
    from: ``R/tracks_db``, each speaker's expression scaled to the median speaker's lip amplitude
    (rule normalise_articulation, video.smk), when the capture has a speaker table
    (``CAPTURE/video.tsv``: a video corpus) and ``video.normalise_articulation`` is on; else
    ``R/tracks``. Held-out recordings are always read from ``R/tracks``: never rescaled."""
    speakers = Path(L.speakers(capture=CAPTURE))
    if speakers.is_file() and config.get("video", {}).get("normalise_articulation", True):
        return L.tracks_db_dir
    return L.tracks_dir


def database_track(utt="{utt}"):
    """A training track as the database stages read it (in :func:`database_tracks_dir`)."""
    return L.track_db(utt) if database_tracks_dir() == L.tracks_db_dir else L.track(utt)
