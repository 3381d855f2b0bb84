"""The statistics of ``animepipe bench lipsync``: lagged r, best lag, bootstrap interval, speaker folds."""

import numpy as np
import pytest

from animepipe.bench.lipsync import best_lag, bootstrap_ci, lagged_r, paired_difference, speaker_folds


def _curve(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.convolve(rng.standard_normal(n + 10), np.ones(5) / 5, mode="same")[5:n + 5]


@pytest.mark.parametrize("delay", [-2, -1, 0, 1, 2])
def test_best_lag_finds_the_delay_with_its_sign(delay):
    a = _curve()
    late = np.roll(a, delay)  # late[t + delay] == a[t]: synthesized `delay` frames late
    lag, r = best_lag(lagged_r(a, late))
    assert lag == delay
    assert r == pytest.approx(1.0, abs=1e-6)


def test_lagged_r_leaves_nan_frames_out_and_lag0_is_plain_pearson():
    a, b = _curve(seed=1), _curve(seed=2)
    rs = lagged_r(a, b)
    assert rs[0] == pytest.approx(np.corrcoef(a, b)[0, 1])
    a2 = a.copy()
    a2[:10] = np.nan
    assert lagged_r(a2, b)[0] == pytest.approx(np.corrcoef(a[10:], b[10:])[0, 1])


def test_best_lag_prefers_the_smaller_lag_on_ties_and_handles_all_nan():
    assert best_lag({-1: 0.5, 0: 0.5, 1: 0.5}) == (0, 0.5)
    lag, r = best_lag({-1: float("nan"), 0: float("nan")})
    assert lag == 0 and np.isnan(r)


def test_bootstrap_interval_covers_the_mean_and_narrows_with_more_clips():
    rng = np.random.default_rng(3)
    few, many = rng.normal(0.4, 0.2, 10), rng.normal(0.4, 0.2, 400)
    lo, hi = bootstrap_ci(few)
    assert lo < np.mean(few) < hi
    lo2, hi2 = bootstrap_ci(many)
    assert lo2 < np.mean(many) < hi2
    assert hi2 - lo2 < (hi - lo) / 3
    # ~ +-1.96 standard errors
    assert (hi2 - lo2) == pytest.approx(2 * 1.96 * np.std(many) / np.sqrt(len(many)), rel=0.2)


def test_bootstrap_interval_ignores_nan_and_needs_two_values():
    assert np.isnan(bootstrap_ci([0.3, float("nan")])).all()
    assert bootstrap_ci([0.2, 0.4, float("nan")], seed=1) == bootstrap_ci([0.2, 0.4], seed=1)


def test_speaker_folds_never_split_a_speaker():
    speakers = {f"c{i}": f"s{i % 7}" for i in range(30)} | {f"d{i}": "big" for i in range(6)}
    folds = speaker_folds(speakers, k=5)
    assert len(folds) == 5
    assert sorted(u for f in folds for u in f) == sorted(speakers)
    for f in folds:
        others = {speakers[u] for g in folds if g is not f for u in g}
        assert not {speakers[u] for u in f} & others
    sizes = [len(f) for f in folds]
    assert max(sizes) - min(sizes) <= 6


def test_paired_difference_is_clip_by_clip_and_narrower_than_the_means():
    rng = np.random.default_rng(4)
    hard = rng.uniform(0, 0.8, 40)  # clip difficulty, shared by both methods
    per = {f"c{i}": {"corpus": "grid" if i % 2 else "lrs2", "a": h + 0.05 + rng.normal(0, 0.01),
                     "b": h + rng.normal(0, 0.01)} for i, h in enumerate(hard)}
    per["c0"]["a"] = float("nan")
    got = paired_difference(per, "a", "b")
    assert got["mean"] == pytest.approx(0.05, abs=0.01)
    lo, hi = got["ci95"]
    assert 0 < lo < 0.05 < hi and hi - lo < 0.02
    a_lo, a_hi = bootstrap_ci([r["a"] for r in per.values()])
    assert a_hi - a_lo > 5 * (hi - lo)
    only = paired_difference(per, "a", "b", corpora=("grid",))
    want = np.mean([r["a"] - r["b"] for r in per.values() if r["corpus"] == "grid"])
    assert only["mean"] == pytest.approx(want, abs=1e-4)


def test_demo_corpus_is_first_takes_of_train_utterances_covering_many_sentences():
    from animepipe.bench._demo_db import demo_utterances
    from animepipe.capture.simulate.corpus import plan_rows

    rows = {r["utterance"]: r for r in plan_rows("demo")}
    utts = demo_utterances()
    assert utts == demo_utterances() and len(set(utts)) == len(utts)
    assert all(rows[u]["split"] == "train" and int(rows[u]["take"]) == 1 for u in utts)
    assert len({rows[u]["sentence"] for u in utts}) >= 40
    assert len({rows[u]["emotion"] for u in utts}) == 5


def test_demo_figures_carry_the_issue_keys():
    from animepipe.bench._demo_db import AUDIO_VARIANTS
    from animepipe.bench.lipsync import _demo_figures

    rng = np.random.default_rng(0)
    per = {}
    for i in range(12):
        corpus = ("grid", "lrs2", "real2")[i % 3]
        row = {"corpus": corpus, "speaker": f"s{i}"}
        base = rng.uniform(0.2, 0.6)
        keys = (("demo_db", 0.1), ("demo_db_speaker_variety", 0.0), ("demo_db_uncalibrated", -0.1),
                *((f"demo_db_{v}", 0.05) for v in AUDIO_VARIANTS))
        for key, bump in keys:
            for cond in ("no_transcript", "transcript"):
                with_text = key in ("demo_db", "demo_db_speaker_variety")
                if cond == "transcript" and (corpus == "real2" or not with_text):
                    continue
                row.update({f"{key}_{cond}_r0": base + bump, f"{key}_{cond}_rbest2": base + bump + 0.02,
                            f"{key}_{cond}_lag": 0.0, f"{key}_{cond}_seconds": 0.1})
        per[f"u{i}"] = row
    t = {"clips": 3, "speakers": 2, "mean_r": 0.5, "simulator_mean_r": 0.4, "simulator_mean_r_hand": 0.3,
         "lead_s": 0.02, "theta_scale": 1.0, "anticipation": 0.8}
    out = _demo_figures(per, {0: t}, utts=list(per))
    for k in ("demo_db_r0_no_transcript", "demo_db_r0_transcript_grid_lrs2",
              "demo_db_uncalibrated_r0_no_transcript", "demo_db_sentences"):
        assert k in out
    assert out["demo_db_minus_uncalibrated_r0_no_transcript"] == pytest.approx(0.2, abs=1e-3)
    assert out["demo_db_calibrated_over_uncalibrated_r0_no_transcript"] > 1
    assert out["demo_db_clips_transcript"] == 8
