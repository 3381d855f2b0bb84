"""Motion decomposition: PCA (95%) + FastICA per group, head pose parameters, safe save/load."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import HEADM, LIPS, UPPER, synth_corpus  # noqa: F401

from animepipe.database.decompose import MotionModel, head_to_params, params_to_head
from animepipe.errors import InputError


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
