# Shared definitions: the capture session (utterances, splits) and the final targets.
# Rule files use: R (results folder), CFG_PATH, CAPTURE (folder with sessions.tsv, C3D, WAV),
# SHEET, UTTS (all utterances), TRAIN, HELDOUT, and the helpers below.

import pandas as pd


def _session_table():
    """The session sheet as a DataFrame, known before any job runs."""
    cap = config["capture"]
    if cap["source"] == "simulate":
        from animepipe.simulate import plan

        return plan(preset=cap["preset"], seed=config["seed"])
    from animepipe.sheet import read_sheet

    sheet = Path(cap["folder"]) / "sessions.tsv"
    df = read_sheet(sheet)
    validate(df, "../../data_schemas/sessions.schema.yaml")
    return df


SESSION = _session_table()
CAPTURE = f"{R}/capture" if config["capture"]["source"] == "simulate" else config["capture"]["folder"]
SHEET = f"{CAPTURE}/sessions.tsv"
UTTS = list(SESSION["utterance"])
TRAIN = list(SESSION.loc[SESSION["split"] == "train", "utterance"])
HELDOUT = list(SESSION.loc[SESSION["split"] == "heldout", "utterance"])
TRANSCRIPT = dict(zip(SESSION["utterance"], SESSION["transcript"]))
EMOTION = dict(zip(SESSION["utterance"], SESSION["emotion"]))


wildcard_constraints:
    utt=r"[A-Za-z0-9][A-Za-z0-9_.-]*",
    clip=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


_TARGETS = []


def add_targets(*paths):
    """Rule files register what `rule all` builds."""
    _TARGETS.extend(paths)


def all_targets(wildcards=None):
    return _TARGETS
