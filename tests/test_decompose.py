"""Motion decomposition: PCA (95%) + FastICA per group, head pose parameters, safe save/load."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from animepipe.decompose import MotionModel, head_to_params, params_to_head
from animepipe.errors import InputError
from animepipe.track import Track

LIPS = [f"LIP_{i}" for i in range(8)]
UPPER = [f"BROW_{i}" for i in range(5)]
HEADM = [f"HEAD_{i}" for i in range(3)]
PHONES = ["sil", "AA", "B", "IY", "M", "S", "T", "UW", "F"]


def synth_corpus(n_utts: int = 12, *, seed: int = 0, rate: float = 60.0, prosody_rate: float = 100.0,
                 emotions=("neutral", "happy", "sad")):
    """A small synthetic corpus: phone-driven lip targets, brow motion, head sway, prosody.

    Returns tracks, phones, prosody (at ``prosody_rate``) dicts by utterance and a sheet.
    """
    rng = np.random.default_rng(seed)
    names = HEADM + UPPER + LIPS
    base = rng.normal(scale=30.0, size=(len(names), 3))
    lip_t = {p: rng.normal(scale=4.0, size=(len(LIPS), 3)) for p in PHONES}
    lip_t["sil"] *= 0.1
    brow_t = {e: rng.normal(scale=2.0, size=(len(UPPER), 3)) for e in emotions}
    pros_mean = {p: rng.normal(size=9) for p in PHONES}
    tracks, phones, prosody, rows = {}, {}, {}, []
    for u in range(n_utts):
        utt = f"u{u:03d}"
        emo = emotions[u % len(emotions)]
        seq = ["sil", *rng.choice(PHONES[1:], size=rng.integers(5, 9)), "sil"]
        durs = rng.uniform(0.03, 0.16, size=len(seq))
        ends = np.cumsum(durs)
        starts = ends - durs
        dur = ends[-1]
        n = int(np.rint(dur * rate))
        t = np.arange(n) / rate
        centres = (starts + ends) / 2
        # Lip motion: targets interpolated between phone centres, plus noise.
        targ = np.stack([lip_t[p] for p in seq])  # (P, 8, 3)
        lips = np.empty((n, len(LIPS), 3))
        for m in range(len(LIPS)):
            for d in range(3):
                lips[:, m, d] = np.interp(t, centres, targ[:, m, d])
        lips += rng.normal(scale=0.05, size=lips.shape)
        brows = brow_t[emo][None] * (0.5 + 0.5 * np.sin(2 * np.pi * 0.7 * t + u))[:, None, None]
        brows = brows + rng.normal(scale=0.05, size=brows.shape)
        markers = np.repeat(base[None], n, axis=0)
        markers[:, len(HEADM):len(HEADM) + len(UPPER)] += brows
        markers[:, len(HEADM) + len(UPPER):] += lips
        params = np.zeros((n, 6))
        params[:, 1] = 0.05 * np.sin(2 * np.pi * 0.3 * t + u)
        params[:, 0] = 0.02 * np.cos(2 * np.pi * 0.2 * t)
        params[:, 3:] = [0.0, 1500.0, 0.0] + rng.normal(scale=0.2, size=(n, 3)).cumsum(axis=0) * 0.1
        tracks[utt] = Track(markers=markers, rate=rate, names=names,
                            groups={"head": HEADM, "upper": UPPER, "lips": LIPS}, head=params_to_head(params),
                            meta={"utterance": utt, "emotion": emo})
        phones[utt] = pd.DataFrame({"utterance": utt, "index": np.arange(len(seq)), "phone": seq,
                                    "start": starts, "end": ends, "word": ["w"] * len(seq)})
        npro = int(np.ceil(dur * prosody_rate))
        tp = np.arange(npro) / prosody_rate
        which = np.clip(np.searchsorted(ends, tp, side="right"), 0, len(seq) - 1)
        prosody[utt] = np.stack([pros_mean[seq[k]] for k in which]) + rng.normal(scale=0.3, size=(npro, 9))
        rows.append({"utterance": utt, "sentence": f"s{u // 2:02d}", "transcript": "x", "emotion": emo,
                     "take": 1 + u % 2, "split": "train"})
    return tracks, phones, prosody, pd.DataFrame(rows)


@pytest.fixture(scope="module")
def corpus():
    return synth_corpus(10, seed=1)


@pytest.fixture(scope="module")
def model(corpus):
    tracks = corpus[0]
    return MotionModel(variance=0.95, seed=3).fit(list(tracks.values()))


def test_head_params_round_trip():
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.normal(scale=0.3, size=(20, 3)), rng.normal(scale=100, size=(20, 3))], axis=1)
    h = params_to_head(p)
    assert np.allclose(h[:, :3, :3] @ h[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(head_to_params(h), p, atol=1e-10)
    assert np.allclose(params_to_head(head_to_params(h)), h, atol=1e-10)


def test_pca_keeps_95_percent_with_fewest_components(corpus, model):
    tracks = list(corpus[0].values())
    for g in ("lips", "upper"):
        gm = model.groups_[g]
        x = np.concatenate([t.flat(g) for t in tracks])
        ev = np.linalg.svd(x - x.mean(axis=0), compute_uv=False) ** 2
        ratio = np.cumsum(ev) / ev.sum()
        k = gm.n_components_
        assert ratio[k - 1] >= 0.95 - 1e-9
        assert k == 1 or ratio[k - 2] < 0.95
        assert np.isclose(gm.explained_variance_ratio_.sum(), ratio[k - 1])
        assert np.allclose(gm.components_ @ gm.components_.T, np.eye(k), atol=1e-10)
    # Lips are driven by 9 phone targets: far fewer components than 24 coordinates.
    assert 2 <= model.groups_["lips"].n_components_ < 24
    assert model.n_components_["head"] == 6


def test_ica_components_are_unit_variance_and_decorrelated(corpus, model):
    s = np.concatenate([model.transform(t)["lips"] for t in corpus[0].values()])
    assert np.allclose(s.mean(axis=0), 0.0, atol=1e-6)
    assert np.allclose(np.cov(s.T, ddof=0), np.eye(s.shape[1]), atol=1e-6)
    gm = model.groups_["lips"]
    assert np.allclose(gm.unmixing_ @ gm.mixing_, np.eye(gm.n_components_), atol=1e-8)
    energy = np.linalg.norm(gm.motion_basis_, axis=0)
    assert np.all(np.diff(energy) <= 1e-12)  # ordered by motion energy


def test_transform_inverse_reconstructs_markers(corpus, model):
    t = next(iter(corpus[0].values()))
    coeffs = model.transform(t)
    assert coeffs["lips"].shape == (t.n_frames, model.groups_["lips"].n_components_)
    assert coeffs["head"].shape == (t.n_frames, 6)
    back = model.inverse_transform(coeffs, template=t)
    assert back.names == t.names and back.rate == t.rate and back.groups == t.groups
    lips = t.index("lips")
    # Over the training set the residual is exactly the variance PCA dropped (at most 5%).
    tracks = list(corpus[0].values())
    x = np.concatenate([u.flat("lips") for u in tracks])
    xr = np.concatenate([model.inverse_group("lips", model.transform(u)["lips"]) for u in tracks])
    lost = np.sum((x - xr) ** 2) / np.sum((x - x.mean(axis=0)) ** 2)
    assert lost <= 0.05 + 1e-9
    assert np.isclose(lost, 1 - model.groups_["lips"].explained_variance_ratio_.sum(), atol=1e-6)
    assert np.allclose(back.head, t.head, atol=1e-9)
    # Head-group markers come back at their mean head-coordinate position.
    hm = t.index("head")
    assert np.allclose(back.markers[:, hm], t.markers[:, hm].mean(axis=0), atol=1e-9)
    m = model.reconstruct_group("lips", coeffs["lips"])
    assert np.allclose(m, back.markers[:, lips])


def test_full_variance_is_lossless(corpus):
    tracks = list(corpus[0].values())
    m = MotionModel(variance=1.0, seed=0).fit(tracks)
    t = tracks[0]
    back = m.inverse_transform(m.transform(t), template=t)
    assert np.allclose(back.markers[:, t.index("lips")], t.markers[:, t.index("lips")], atol=1e-6)


def test_save_load_identical(tmp_path, corpus, model):
    p = tmp_path / "pca_ica.npz"
    model.save(p)
    with np.load(p, allow_pickle=False) as z:  # no pickled objects inside
        assert "lips/unmixing" in z.files
    m2 = MotionModel.load(p)
    for g in model.groups_:
        a, b = model.groups_[g], m2.groups_[g]
        for key in ("mean_", "components_", "unmixing_", "mixing_", "ica_mean_"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), (g, key)
        assert a.names_ == b.names_ and a.n_components_ == b.n_components_
    t = next(iter(corpus[0].values()))
    c1, c2 = model.transform(t), m2.transform(t)
    for g in c1:
        assert np.array_equal(c1[g], c2[g])


def test_fit_is_deterministic(corpus, model):
    m2 = MotionModel(variance=0.95, seed=3).fit(list(corpus[0].values()))
    assert np.array_equal(m2.groups_["lips"].unmixing_, model.groups_["lips"].unmixing_)


def test_head_ica_option(corpus):
    m = MotionModel(seed=0, head_ica=True).fit(list(corpus[0].values()))
    t = next(iter(corpus[0].values()))
    c = m.transform(t)
    k = m.groups_["head"].n_components_
    assert c["head"].shape == (t.n_frames, k) and k <= 6
    back = m.inverse_transform(c, template=t)
    assert np.allclose(back.head[:, :3, 3], t.head[:, :3, 3], atol=2.0)


def test_bad_inputs(tmp_path, corpus):
    tracks = list(corpus[0].values())
    with pytest.raises(InputError):
        MotionModel().fit([])
    other = tracks[1].select(HEADM + UPPER + LIPS[:-1])
    with pytest.raises(InputError, match="lips"):
        MotionModel().fit([tracks[0], other])
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError):
        MotionModel.load(bad)
