"""Recognition without a transcript: words (language model + forced alignment) against the phone
loop on real speech, the phone-loop fallback, ``animepipe transcribe`` and the speech settings."""

from __future__ import annotations

import dataclasses
import logging
import math

import pytest
import yaml

from animepipe.audio import read_audio
from animepipe.bench.align import edit_distance
from animepipe.errors import InputError
from animepipe.io.textgrid import read_textgrid
from animepipe.speech import align as A
from animepipe.speech import recognize as R
from animepipe.speech.prosody import ProsodyParams, prosody_params


@pytest.fixture(scope="module")
def mary(shared_data):
    path = shared_data / "alignment" / "praatio" / "mary.wav"
    if not path.exists():
        pytest.skip(f"praatio recording not found: {path}")
    return path


def _per(ref, hyp) -> float:
    r = [p for p in ref["phone"] if p != "sil"]
    return edit_distance(r, [p for p in hyp["phone"] if p != "sil"]) / len(r)


def test_word_recognition_beats_the_phone_loop_on_real_speech(mary):
    audio = read_audio(mary).resample(16000)
    ref = A.align(audio, "Mary rolled the barrel.")
    words = A.align(audio, None, utterance="mary")
    phones = A.align(audio, None, config={"recognizer": "phones"})
    # measured: words 0.07 ("mary roll the barrel"), phone loop 0.43
    assert words.attrs["recognizer"] == "words"
    assert _per(ref, words) <= 0.2
    assert _per(ref, phones) > _per(ref, words)
    assert [w for _, _, w in A.word_intervals(words)][0] == "mary"
    conf = words.attrs["confidence"]
    assert len(conf) == len(words) and all(0.0 <= c <= 1.0 for c in conf)
    A.validate_table(words, duration=audio.duration)


def test_low_word_confidence_falls_back_to_the_phone_loop(mary, caplog):
    audio = read_audio(mary).resample(16000)
    with caplog.at_level(logging.WARNING, logger="animepipe.speech.recognize"):
        df = R.recognize(audio, config={"min_word_confidence": 1.0})
    assert df.attrs["recognizer"] == "phones"
    assert (df["word"] == "").all() and (df["phone"] != "sil").sum() >= 8
    assert any("phone-loop" in r.getMessage() for r in caplog.records)
    with pytest.raises(InputError, match="recognizer"):
        R.recognize(audio, config={"recognizer": "letters"})


def test_transcribe_writes_words_phones_and_a_textgrid(mary, tmp_path):
    import pandas as pd

    from animepipe.cli import main

    assert main(["transcribe", str(mary), "-o", str(tmp_path)]) == 0
    phones, words, xmax = read_textgrid(tmp_path / "mary.TextGrid")
    assert xmax == pytest.approx(read_audio(mary).duration, abs=1e-3)
    assert [w for _, _, w in words][:1] == ["mary"] and len(words) >= 3
    assert phones[0][0] == 0.0 and all(a[1] == pytest.approx(b[0]) for a, b in zip(phones, phones[1:]))
    w = pd.read_csv(tmp_path / "mary.words.tsv", sep="\t")
    p = pd.read_csv(tmp_path / "mary.phones.tsv", sep="\t")
    assert list(w.columns) == ["word", "start", "end", "confidence"] and len(w) == len(words)
    assert list(p.columns) == ["phone", "start", "end", "word", "confidence"] and len(p) == len(phones)
    assert w["confidence"].between(0, 1).all()


def test_speech_settings_defaults_are_the_schemas(root):
    schema = yaml.safe_load((root / "data_schemas" / "config.schema.yaml").read_text())["properties"]
    for cls in (A.AlignParams, ProsodyParams):
        props = schema[cls.SECTION]["properties"]
        fields = {f.name: f for f in dataclasses.fields(cls)}
        assert set(props) == set(fields), cls.SECTION
        for name, f in fields.items():
            want = props[name].get("default")
            got = f.default
            assert (want is None and got is None) or math.isclose(got, want) if isinstance(want, float) \
                else got == want, (cls.SECTION, name)
    assert A.AlignParams().recognizer == "words"
    assert A.align_params({"align": {"sub_frame_shifts": 1}, "seed": 1}).sub_frame_shifts == 1
    assert A.align_params({"seed": 1}) == A.AlignParams()  # a whole config without the section
    assert prosody_params({"prosody": {"n_coeffs": 5}}).n_coeffs == 5
    with pytest.raises(InputError, match="unknown setting 'beems'"):
        A.align_params({"align": {"beems": 1e-3}})
    with pytest.raises(AttributeError):
        A.AlignParams().beam = 1.0  # frozen


def test_bench_edit_distance_and_clip_list(shared_data):
    from collections import Counter

    from animepipe.bench.align import recognition_clips

    assert edit_distance(list("kitten"), list("sitting")) == 3
    assert edit_distance([], ["AH"]) == 1 and edit_distance(["AH", "B"], ["AH", "B"]) == 0
    clips = recognition_clips(shared_data, stride=12)
    n = Counter(c for c, _, _ in clips)
    if n["ravdess"] == 0:
        pytest.skip("no RAVDESS clips in the shared data")
    assert n["ravdess"] == 60  # 720 / 12
    assert all(text.strip() and path.exists() for _, path, text in clips)
    rav = [p.stem.split("-") for c, p, _ in clips if c == "ravdess"]
    assert {r[4] for r in rav} == {"01", "02"} and {r[5] for r in rav} == {"01", "02"}  # sentences, takes
    assert len({r[2] for r in rav}) == 8  # every emotion


def test_speech_runs_leave_out_long_pauses():
    """Issue 17: word recognition decodes the speech runs an energy detector finds; pauses
    longer than the gap split runs, shorter ones stay inside, margins on both sides."""
    import numpy as np

    rate = 16000
    t = np.arange(rate) / rate
    tone = 0.3 * np.sin(2 * np.pi * 220 * t)

    def quiet(s):
        return np.zeros(int(s * rate))

    x = np.concatenate([quiet(1.0), tone[: rate // 2], quiet(2.0), tone[: rate // 2], quiet(0.3),
                        tone[: int(0.3 * rate)], quiet(1.0)])
    pcm = (x * 32767).astype("<i2").tobytes()
    runs = R.speech_runs(pcm, threshold_db=25.0, margin_s=0.5, min_gap_s=1.0)
    assert runs == [(int(0.5 * rate), int(2.0 * rate)), (int(3.0 * rate), int(5.1 * rate))]
    one = R.speech_runs(pcm, threshold_db=25.0, margin_s=0.5, min_gap_s=3.0)  # no pause that long
    assert one == [(int(0.5 * rate), int(5.1 * rate))]
    assert R.speech_runs(b"\0\0" * rate, threshold_db=25.0, margin_s=0.5, min_gap_s=1.0) == [(0, rate)]


def test_speech_only_recognition_keeps_the_clips_time(mary):
    """A clip with two seconds of silence before it: the words are recognised in its speech run
    and their times are the clip's (offset back), as the whole-clip decode's."""
    import numpy as np

    from animepipe.audio import Audio

    audio = read_audio(mary).resample(16000)
    padded = Audio(np.concatenate([np.zeros(2 * 16000, dtype=np.float32), audio.samples]), 16000)
    whole = A.align(padded, None, config={"word_speech_only": False})
    runs = A.align(padded, None)
    assert [w[0] for w in runs.attrs["recognized"]] == [w[0] for w in whole.attrs["recognized"]]
    for a, b in zip(runs.attrs["recognized"], whole.attrs["recognized"]):
        assert abs(a[1] - b[1]) <= 0.05 and a[1] >= 1.5  # in the clip's time, after the pause
