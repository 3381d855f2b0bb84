"""The Anime Graph: nodes per phoneme instance, edges, curves, storage, candidates."""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import pandas as pd
import pytest
from helpers import ROOT
from synthetic import synth_corpus

from animepipe.database.decompose import MotionModel
from animepipe.database.graph import (
    COLUMNS,
    AnimeGraph,
    arrow_schema,
    build_graph,
    phone_curves,
    phone_frames,
)
from animepipe.errors import InputError


@pytest.fixture(scope="module")
def corpus():
    return synth_corpus(14, seed=2)


@pytest.fixture(scope="module")
def model(corpus):
    return MotionModel(seed=0).fit(list(corpus[0].values()))


@pytest.fixture(scope="module")
def graph(corpus, model):
    tracks, phones, prosody, sheet = corpus
    return build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet, model=model,
                       prosody_rate=100.0, min_candidates=3)


def test_phone_frames_rule():
    s, e = phone_frames([0.0, 0.1, 0.104, 0.2, 0.99], [0.1, 0.104, 0.2, 0.2, 1.2], rate=60.0, n_frames=60)
    assert s.tolist() == [0, 6, 6, 12, 59]
    assert e.tolist() == [6, 7, 12, 13, 60]  # zero-frame phones get one frame; clipped to the track


def test_nodes_one_per_phone_with_edges(corpus, graph):
    tracks, phones, _, sheet = corpus
    nodes = graph.nodes
    assert list(nodes.columns) == COLUMNS
    assert len(nodes) == sum(len(p) for p in phones.values())
    assert nodes["node_id"].tolist() == list(range(len(nodes)))
    for c in ("node_id", "take", "index", "start_frame", "end_frame", "n_frames", "prev", "next"):
        assert nodes[c].dtype == np.int32, c
    assert (nodes["n_frames"] >= 1).all()
    assert (nodes["n_frames"] == nodes["end_frame"] - nodes["start_frame"]).all()
    for utt, ph in phones.items():
        sub = nodes[nodes["utterance"] == utt]
        ids = sub["node_id"].to_numpy()
        assert sub["phone"].tolist() == list(ph["phone"])
        assert sub["prev"].tolist() == [-1, *ids[:-1]]
        assert sub["next"].tolist() == [*ids[1:], -1]
        row = sheet[sheet["utterance"] == utt].iloc[0]
        assert set(sub["emotion"]) == {row["emotion"]} and set(sub["sentence"]) == {row["sentence"]}
        exp = np.rint(ph["start"].to_numpy() * tracks[utt].rate).astype(int)
        assert sub["start_frame"].tolist() == list(np.minimum(exp, tracks[utt].n_frames - 1))
    assert "sil" in graph.phones_present
    i = 5
    assert graph.successor(i) == nodes["next"][i] and graph.predecessor(graph.successor(i)) == i


def test_node_curves_are_the_utterance_frames(corpus, graph, model):
    tracks = corpus[0]
    nodes = graph.nodes
    for i in (0, 3, len(nodes) - 1):
        r = nodes.iloc[i]
        coeffs = model.transform(tracks[r["utterance"]])
        for g in ("lips", "upper", "head"):
            assert np.allclose(graph.motion(i, g), coeffs[g][r["start_frame"]:r["end_frame"]])
        assert graph.prosody(i).shape == (r["n_frames"], 9)
        assert graph.motion(i).shape == (r["n_frames"], model.groups_["lips"].n_components_)
    assert np.array_equal(graph.first_frames("lips")[4], graph.motion(4)[0])
    assert np.array_equal(graph.last_frames("upper")[4], graph.motion(4, "upper")[-1])
    # Context frames around a node come from the same utterance.
    mid = int(np.flatnonzero((nodes["prev"] >= 0) & (nodes["next"] >= 0))[0])
    r = nodes.iloc[mid]
    full = model.transform(tracks[r["utterance"]])["lips"]
    before = graph.frames_before(mid, 5)
    after = graph.frames_after(mid, 5)
    s, e = r["start_frame"], r["end_frame"]
    assert np.allclose(before, full[max(s - 5, 0):s]) and np.allclose(after, full[e:e + 5])
    assert np.allclose(graph.utterance_curve(r["utterance"]), full)
    # Prosody is the utterance's features resampled to the motion rate.
    m = graph.markers(mid)
    assert m["lips"].shape == (r["n_frames"], 8, 3)


def test_prosody_resampling(corpus):
    _, phones, prosody, _ = corpus
    utt = "u000"
    curves = phone_curves(phones[utt], prosody[utt], rate=60.0, features_rate=100.0)
    assert len(curves) == len(phones[utt]) and all(len(c) >= 1 for c in curves)
    # First phone's curve starts at t=0, i.e. the first feature frame.
    assert np.allclose(curves[0][0], prosody[utt][0])


def test_candidates_emotion_and_fallback(graph, caplog):
    nodes = graph.nodes
    aa = graph.candidates("AA")
    assert np.array_equal(aa, np.flatnonzero(nodes["phone"] == "AA"))
    happy = graph.candidates("AA", "happy")
    assert set(nodes["emotion"][happy]) == {"happy"} and len(happy) >= 3
    # Too few nodes of the emotion: all of the phone.
    assert np.array_equal(graph.candidates("AA", "happy", min_candidates=10_000), aa)
    assert np.array_equal(graph.candidates("AA", "angry"), aa)  # no angry nodes at all
    # P is absent: its viseme class (bilabial B, M) stands in, with a warning.
    with caplog.at_level(logging.WARNING, logger="animepipe.database.graph"):
        p = graph.candidates("P")
    assert set(nodes["phone"][p]) == {"B", "M"}
    assert "not in the graph" in caplog.text
    assert graph.candidates("aa1").tolist() == aa.tolist()  # labels normalised
    pairs = graph.connected_pairs("sil", "AA")
    for a, b in pairs:
        assert nodes["phone"][a] == "sil" and nodes["phone"][b] == "AA" and graph.successor(a) == b


def test_save_load_round_trip(tmp_path, graph):
    graph.save(tmp_path / "g")
    assert sorted(p.name for p in (tmp_path / "g").iterdir()) == ["curves.h5", "nodes.parquet"]
    g2 = AnimeGraph.load(tmp_path / "g")
    pd.testing.assert_frame_equal(g2.nodes, graph.nodes)
    for grp in ("lips", "upper", "head", "prosody"):
        assert np.array_equal(g2.curve(grp), graph.curve(grp))
    assert np.array_equal(g2.offsets, graph.offsets) and g2.rate == graph.rate
    assert g2.min_candidates == 3 and g2.utterances == graph.utterances
    assert g2._context is None  # read on first use
    assert np.array_equal(g2.frames_after(2, 4), graph.frames_after(2, 4))
    eager = AnimeGraph.load(tmp_path / "g", lazy_context=False)
    for u in graph.utterances[:3]:
        assert np.array_equal(eager.utterance_curve(u, "upper"), graph.utterance_curve(u, "upper"))
    # The embedded model reconstructs the same markers.
    assert np.array_equal(g2.markers(7)["lips"], graph.markers(7)["lips"])
    p = tmp_path / "m.npz"
    graph.model.save(p)
    g3 = AnimeGraph.load(tmp_path / "g", p, min_candidates=1)
    assert g3.min_candidates == 1 and np.array_equal(g3.model.groups_["lips"].mixing_,
                                                     graph.model.groups_["lips"].mixing_)


def test_node_table_is_read_once_then_from_its_cache_without_pandas(tmp_path, graph, monkeypatch):
    """Issue 17: the node table's columns are kept in the cache folder, named by the file's
    sha256; the next load reads them there (no pyarrow, no pandas in a fresh process); the
    DataFrame built from them on first use equals the Parquet file's; another file, another entry."""
    import subprocess
    import sys

    import pyarrow.parquet as pq

    from animepipe.database.graph import read_node_columns

    monkeypatch.setenv("ANIMEPIPE_CACHE", str(tmp_path / "cache"))
    graph.save(tmp_path / "g")
    g1 = AnimeGraph.load(tmp_path / "g")
    entries = sorted(p.name for p in (tmp_path / "cache").glob("nodes-*.npz"))
    assert len(entries) == 1
    g2 = AnimeGraph.load(tmp_path / "g")
    truth = pq.read_table(tmp_path / "g" / "nodes.parquet").to_pandas()
    for g in (g1, g2):
        pd.testing.assert_frame_equal(g.nodes, truth)
        assert g.phones_present == sorted(set(truth["phone"]))
        assert np.array_equal(g.utt_row_, [g.utterances.index(u) for u in truth["utterance"]])
    cols = read_node_columns(tmp_path / "g" / "nodes.parquet")
    assert [c for c in cols] == COLUMNS and cols["phone"].dtype == object and cols["prev"].dtype == np.int32
    code = ("import sys; from animepipe.database.graph import AnimeGraph; "
            f"g = AnimeGraph.load({str(tmp_path / 'g')!r}); "
            "print(len(g), 'pandas' in sys.modules, 'pyarrow' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "ANIMEPIPE_CACHE": str(tmp_path / "cache")})
    assert out.stdout.split() == [str(len(graph)), "False", "False"]
    # a changed node table is another file: parsed again, a second entry
    other = graph.nodes.copy()
    other.loc[0, "word"] = "changed"
    AnimeGraph(nodes=other, curves={g: graph.curve(g) for g in (*graph.groups, "prosody")},
               offsets=graph.offsets, context={g: graph._ctx(g) for g in (*graph.groups, "prosody")},
               context_offsets=graph.context_offsets, utterances=graph.utterances, rate=graph.rate,
               model=graph.model).save(tmp_path / "h")
    assert AnimeGraph.load(tmp_path / "h").nodes["word"].iloc[0] == "changed"
    assert len(list((tmp_path / "cache").glob("nodes-*.npz"))) == 2


def test_node_schema_document_matches_parquet(tmp_path, graph):
    import pyarrow.parquet as pq

    doc = json.loads((ROOT / "data_schemas" / "nodes.schema.json").read_text())
    assert list(doc["properties"]) == COLUMNS
    schema = arrow_schema()
    for name, prop in doc["properties"].items():
        assert str(schema.field(name).type) == prop["x-arrow-type"], name
    graph.save(tmp_path / "g")
    on_disk = pq.read_schema(tmp_path / "g" / "nodes.parquet")
    assert on_disk.names == COLUMNS
    assert [str(f.type) for f in on_disk] == [str(f.type) for f in schema]


def test_bad_inputs(tmp_path, corpus, model):
    tracks, phones, prosody, sheet = corpus
    with pytest.raises(InputError, match="missing"):
        AnimeGraph.load(tmp_path)
    with pytest.raises(InputError, match="no phone table"):
        build_graph(tracks=tracks, phones={k: v for k, v in phones.items() if k != "u001"}, prosody=prosody,
                    sheet=sheet, model=model)
    with pytest.raises(InputError, match="not in the session sheet"):
        build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet.iloc[1:], model=model)
    bad = dict(prosody)
    bad["u000"] = bad["u000"][:, :5]
    with pytest.raises(InputError, match="prosody"):
        build_graph(tracks=tracks, phones=phones, prosody=bad, sheet=sheet, model=model)
    (tmp_path / "keep.txt").write_text("not a graph")
    with pytest.raises(InputError, match="other files"):
        build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet, model=model,
                    prosody_rate=100.0).save(tmp_path)
    assert (tmp_path / "keep.txt").exists()
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "nodes.parquet").write_text("junk")
    (tmp_path / "x" / "curves.h5").write_text("junk")
    with pytest.raises(InputError):
        AnimeGraph.load(tmp_path / "x")


def _paper_size_graph(n_nodes: int = 10_000, frames_per_node: int = 36, seed: int = 0) -> AnimeGraph:
    """A graph of the paper's size with random curves (for storage speed, not content)."""
    rng = np.random.default_rng(seed)
    per_utt = 8
    n_utt = n_nodes // per_utt
    lengths = rng.integers(1, 2 * frames_per_node, size=n_nodes)
    ids = np.arange(n_nodes)
    utt = ids // per_utt
    first = ids % per_utt == 0
    last = ids % per_utt == per_utt - 1
    starts = np.zeros(n_nodes, dtype=np.int64)
    for u in range(n_utt):
        sl = slice(u * per_utt, (u + 1) * per_utt)
        starts[sl] = np.concatenate([[0], np.cumsum(lengths[sl])[:-1]])
    phones = np.array(["sil", "AA", "B", "IY", "M", "S", "T", "UW"])[ids % 8]
    nodes = pd.DataFrame({
        "node_id": ids, "utterance": [f"u{u:05d}" for u in utt], "sentence": [f"s{u:05d}" for u in utt],
        "take": 1, "emotion": np.array(["neutral", "happy", "sad", "angry", "frustrated"])[utt % 5],
        "index": ids % per_utt, "phone": phones, "word": "w", "start_frame": starts,
        "end_frame": starts + lengths, "n_frames": lengths,
        "prev": np.where(first, -1, ids - 1), "next": np.where(last, -1, ids + 1)})
    for c in ("node_id", "take", "index", "start_frame", "end_frame", "n_frames", "prev", "next"):
        nodes[c] = nodes[c].astype(np.int32)
    total = int(lengths.sum())
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    dims = {"lips": 10, "upper": 6, "head": 6, "prosody": 9}
    curves = {g: rng.normal(size=(total, k)) for g, k in dims.items()}
    ctx_off = offsets[::per_utt]
    return AnimeGraph(nodes=nodes, curves=curves, offsets=offsets, context=curves, context_offsets=ctx_off,
                      utterances=[f"u{u:05d}" for u in range(n_utt)], rate=120.0)


def test_load_is_fast_at_paper_scale(tmp_path):
    g = _paper_size_graph()
    g.save(tmp_path / "g")
    AnimeGraph.load(tmp_path / "g")  # warm the page cache
    t0 = time.perf_counter()
    g2 = AnimeGraph.load(tmp_path / "g")
    seconds = time.perf_counter() - t0
    assert len(g2) == 10_000
    assert seconds < 1.0, f"load took {seconds:.2f} s"


# --------------------------------------------------------------------------- CLI on the simulator
@pytest.fixture(scope="module")
def tiny_inputs(tmp_path_factory):
    """The tiny simulated session; truth head-coordinate tracks and phones stand in for the
    clean and align stages, prosody from the real RASTA-PLP of each take's audio."""
    pytest.importorskip("animepipe.capture.simulate")
    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.capture.simulate import simulate_session
    from animepipe.speech.prosody import prosody_features, save_prosody
    from animepipe.track import Track

    root = tmp_path_factory.mktemp("tiny")
    sim = root / "capture"
    simulate_session(sim, preset="tiny", seed=3)
    sheet = read_sheet(sim / "sessions.tsv")
    out = {"sheet": sim / "sessions.tsv", "train": [], "heldout": []}
    for d in ("tracks", "phones", "prosody"):
        (root / d).mkdir()
    for rec in sheet.to_dict("records"):
        utt = rec["utterance"]
        track = Track.load(sim / "truth" / f"{utt}.head.h5")
        track.save(root / "tracks" / f"{utt}.h5")
        ph = pd.read_csv(sim / "truth" / f"{utt}.phones.tsv", sep="\t", keep_default_na=False)
        ph.to_parquet(root / "phones" / f"{utt}.parquet")
        feats = prosody_features(read_audio(sim / f"{utt}.wav"), frame_rate=track.rate,
                                 n_frames=track.n_frames)
        save_prosody(root / "prosody" / f"{utt}.h5", feats, track.rate)
        out[rec["split"]].append(utt)
    out["root"] = root
    return out


def _args(d, utts, kind, ext):
    return [str(d["root"] / kind / f"{u}.{ext}") for u in utts]


def test_cli_decompose_and_graph(tiny_inputs, tmp_path, capsys):
    from animepipe.cli import main

    d = tiny_inputs
    cfg = str(ROOT / "config" / "config.yaml")
    model = tmp_path / "models" / "pca_ica.npz"
    rc = main(["decompose", "--config", cfg, "--sheet", str(d["sheet"]), "--tracks",
               *_args(d, d["train"], "tracks", "h5"), "-o", str(model)])
    assert rc == 0 and model.exists()
    out = capsys.readouterr().out
    assert "lips:" in out and "components" in out
    m = MotionModel.load(model)
    assert m.n_tracks_ == len(d["train"]) and m.groups_["lips"].explained_variance_ratio_.sum() >= 0.95
    gdir = tmp_path / "graph"
    rc = main(["graph", "--config", cfg, "--sheet", str(d["sheet"]), "--model", str(model),
               "--tracks", *_args(d, d["train"], "tracks", "h5"),
               "--phones", *_args(d, d["train"], "phones", "parquet"),
               "--prosody", *_args(d, d["train"], "prosody", "h5"), "-o", str(gdir)])
    assert rc == 0
    g = AnimeGraph.load(gdir)
    n_phones = sum(len(pd.read_parquet(p)) for p in _args(d, d["train"], "phones", "parquet"))
    assert len(g) == n_phones and set(g.nodes["utterance"]) == set(d["train"])
    assert g.rate == 120.0 and g.dims["prosody"] == 9 and "sil" in g.phones_present
    assert g.model is not None and g.dims["lips"] == m.groups_["lips"].n_components_
    # A training utterance, searched with its own phones and prosody, is found again exactly.
    from animepipe.synthesis.search import search

    utt = d["train"][0]
    sub = g.nodes[g.nodes["utterance"] == utt]
    curves = [g.prosody(i) for i in sub["node_id"]]
    r = search(g, phones=list(sub["phone"]), prosody=curves, emotion=None)
    assert r.n_jumps == 0 and np.array_equal(r.path, sub["node_id"].to_numpy())


def test_cli_refuses_bad_input_without_output(tiny_inputs, tmp_path, capsys):
    from animepipe.cli import main

    d = tiny_inputs
    cfg = str(ROOT / "config" / "config.yaml")
    model = tmp_path / "pca_ica.npz"
    assert d["heldout"], "tiny preset has held-out utterances"
    rc = main(["decompose", "--config", cfg, "--sheet", str(d["sheet"]), "--tracks",
               *_args(d, d["train"] + d["heldout"][:1], "tracks", "h5"), "-o", str(model)])
    assert rc == 2 and not model.exists()
    assert "not a training utterance" in capsys.readouterr().err
    rc = main(["decompose", "--config", cfg, "--sheet", str(d["sheet"]), "--tracks",
               *_args(d, d["train"], "tracks", "h5"), "-o", str(model)])
    assert rc == 0
    bad = tmp_path / "broken.h5"
    bad.write_text("junk")
    gdir = tmp_path / "graph"
    rc = main(["graph", "--config", cfg, "--sheet", str(d["sheet"]), "--model", str(model),
               "--tracks", *_args(d, d["train"], "tracks", "h5"),
               "--phones", *_args(d, d["train"], "phones", "parquet"),
               "--prosody", *_args(d, d["train"][1:], "prosody", "h5"), "-o", str(gdir)])
    assert rc == 2 and not gdir.exists()
    assert "no prosody" in capsys.readouterr().err


def test_gaps_are_skipped_in_fit_and_filled_in_graph(corpus, caplog):
    tracks, phones, prosody, sheet = corpus
    gappy = dict(tracks)
    t = tracks["u001"]
    m = t.markers.copy()
    m[10:14, t.index("lips")[:2]] = np.nan  # a short gap in two lip markers
    gappy["u001"] = t.with_markers(m)
    with caplog.at_level(logging.WARNING):
        model = MotionModel(seed=0).fit(list(gappy.values()))
        g = build_graph(tracks=gappy, phones=phones, prosody=prosody, sheet=sheet, model=model,
                        prosody_rate=100.0)
    assert "left out of the lips fit" in caplog.text and "filled by interpolation" in caplog.text
    assert np.isfinite(g.curve("lips")).all()
    full = g.utterance_curve("u001")
    ref = model.transform(t)["lips"]
    assert np.allclose(full[:10], ref[:10]) and np.allclose(full[14:], ref[14:])
