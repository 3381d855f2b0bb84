"""The Anime Graph (paper section 4.1): one node per phoneme instance of every training utterance.

A node ``a = <P, C, A, E>`` holds the phoneme label P, the prosody curve C (nine RASTA-PLP
trajectories over the phoneme's frames), the motion segment A (ICA coefficients of each
motion group over those frames; :class:`animepipe.database.decompose.MotionModel` maps them back to
markers) and the emotion label E, plus where it came from (utterance, sentence, take, phone
index, frames). Consecutive phonemes of one utterance are joined by a directed edge
(``prev``/``next``), so each utterance is a linked list and all of them form the graph.

Frames: a phone [start, end) in seconds covers motion frames ``round(start * rate)`` to
``round(end * rate)`` (exclusive), clipped to the track; a phone shorter than half a frame
still gets one frame. Prosody is resampled to the motion frame rate, so C and A of a node have
the same number of rows.

Storage (``data_schemas/nodes.schema.json`` and ``data_schemas/curves.md``):
``DIR/nodes.parquet`` (the node table) and ``DIR/curves.h5`` (node-ordered curves with offsets,
every frame of every training utterance for context, and the motion model).

API (stable)
------------
``build_graph(*, tracks, phones, prosody, sheet, model, prosody_rate=None, min_candidates=10) -> AnimeGraph``
``AnimeGraph.load(dir, model_path=None, *, min_candidates=None, lazy_context=True)``, ``graph.save(dir)``
(the context copy of the curves is read on first use of a context accessor, or by ``load_context()``)
Attributes: ``nodes`` (DataFrame, columns :data:`COLUMNS`), ``rate`` (Hz), ``groups``
(("lips", "upper", "head")), ``dims`` ({group: k}), ``model`` (MotionModel or None),
``next_`` / ``prev_`` (N,) int arrays (-1 = none), ``offsets`` (N + 1,), ``phones_present``.
Accessors: ``motion(i, group="lips") -> (n_i, k)``, ``prosody(i) -> (n_i, 9)``,
``curve(group) -> (total_frames, k)`` (all nodes stacked; node i is rows
``offsets[i]:offsets[i + 1]``), ``candidates(phone, emotion=None, *, min_candidates=None)``,
``successor(i)``, ``predecessor(i)``, ``first_frames(group)`` / ``last_frames(group)`` -> (N, k),
``frames_before(i, n, group)`` / ``frames_after(i, n, group)`` (context frames of the same
utterance, up to n), ``utterance_curve(utt, group)``, ``connected_pairs(phone_a, phone_b) -> (K, 2)``
(node pairs (a, next[a]) with those phones, for blending examples), ``markers(i)`` (lips and
upper back to markers, needs the model).
Helpers: ``phone_frames(start, end, *, rate, n_frames)`` (the frame rule above),
``resample_curve(x, *, rate_from, rate_to, n_frames)``, ``phone_curves(phones, features, *, rate,
features_rate=None)`` (per-phone prosody curves of an input utterance, for the search).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from animepipe.atomic import atomic_dir
from animepipe.database.decompose import MotionModel, _head_params_many
from animepipe.errors import InputError
from animepipe.progress import progress
from animepipe.track import Track, interp_gaps
from animepipe.vocab import SILENCE, normalize_phone, viseme_of

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)

FORMAT = "animepipe.database.graph/1"
GROUPS = ("lips", "upper", "head")
PROSODY = "prosody"
N_PROSODY = 9

#: Node table columns, in order (Arrow types in :func:`arrow_schema`).
COLUMNS = ["node_id", "utterance", "sentence", "take", "emotion", "index", "phone", "word",
           "start_frame", "end_frame", "n_frames", "prev", "next"]
_INT_COLUMNS = ["node_id", "take", "index", "start_frame", "end_frame", "n_frames", "prev", "next"]
_STR_COLUMNS = ["utterance", "sentence", "emotion", "phone", "word"]


def arrow_schema():
    """The node table's Arrow schema (documented in ``data_schemas/nodes.schema.json``)."""
    import pyarrow as pa

    types = {c: pa.int32() for c in _INT_COLUMNS} | {c: pa.string() for c in _STR_COLUMNS}
    return pa.schema([pa.field(c, types[c], nullable=False) for c in COLUMNS],
                     metadata={"format": FORMAT})


# --------------------------------------------------------------------------- frame helpers
def phone_frames(start, end, *, rate: float, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame spans of phones: ``round(t * rate)``, clipped to [0, n_frames], at least one frame.

    Parameters
    ----------
    start, end : array_like (P,)
        Phone times in seconds.
    rate : float
        Frame rate in Hz.
    n_frames : int
        Frames of the utterance (>= 1).

    Returns
    -------
    start_frame, end_frame : ndarray of int64 (P,)
        Half-open frame spans with ``end_frame > start_frame``.
    """
    if n_frames < 1:
        raise ValueError("the utterance has no frames")
    s = np.clip(np.rint(np.asarray(start, dtype=np.float64) * rate), 0, n_frames).astype(np.int64)
    e = np.clip(np.rint(np.asarray(end, dtype=np.float64) * rate), 0, n_frames).astype(np.int64)
    s = np.minimum(s, n_frames - 1)
    e = np.maximum(e, s + 1)
    return s, e


def resample_curve(x: np.ndarray, *, rate_from: float, rate_to: float, n_frames: int) -> np.ndarray:
    """Linearly resample a curve (T, d) sampled at ``rate_from`` to ``n_frames`` frames at ``rate_to``.

    Frame f of the output lies at time f / rate_to; times past either end hold the edge value.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"curve must be (T >= 1, d), got {x.shape}")
    if abs(rate_from - rate_to) < 1e-9 and len(x) == n_frames:
        return x.copy()
    t_out = np.arange(n_frames) / rate_to
    t_in = np.arange(len(x)) / rate_from
    return np.stack([np.interp(t_out, t_in, x[:, j]) for j in range(x.shape[1])], axis=1)


def phone_curves(phones: pd.DataFrame, features: np.ndarray, *, rate: float,
                 features_rate: float | None = None, n_frames: int | None = None) -> list[np.ndarray]:
    """Per-phone curves of an input utterance, with the graph's frame rule.

    Parameters
    ----------
    phones : DataFrame
        Phone table (``start``, ``end`` in seconds), in order.
    features : ndarray (T, d)
        Prosody features of the whole utterance, sampled at ``features_rate`` (default ``rate``).
    rate : float
        The graph's frame rate (``graph.rate``): the output is sampled at it.
    n_frames : int, optional
        Frames of the utterance at ``rate`` (default: the features' duration, or the last
        phone's end if later).

    Returns
    -------
    list of ndarray (n_i, d), one per phone, each with at least one frame.
    """
    features_rate = rate if features_rate is None else features_rate
    if n_frames is None:
        dur = max(len(features) / features_rate, float(phones["end"].max()) if len(phones) else 0.0)
        n_frames = max(int(np.rint(dur * rate)), 1)
    curve = resample_curve(features, rate_from=features_rate, rate_to=rate, n_frames=n_frames)
    s, e = phone_frames(phones["start"].to_numpy(), phones["end"].to_numpy(), rate=rate, n_frames=n_frames)
    return [curve[a:b] for a, b in zip(s, e)]


# --------------------------------------------------------------------------- the graph
class AnimeGraph:
    """Anime nodes with their curves; build with :func:`build_graph` or :meth:`load`.

    Parameters
    ----------
    nodes : DataFrame
        The node table (:data:`COLUMNS`), row i = node i.
    curves : dict of str to ndarray (total_frames, k)
        Node-ordered ``lips``, ``upper``, ``head`` and ``prosody`` rows.
    offsets : ndarray (N + 1,)
        Node i owns rows ``offsets[i]:offsets[i + 1]``.
    context : dict of str to ndarray (total_utt_frames, k), or None
        Every frame of every training utterance, per group and prosody, utterance after
        utterance. None: read from ``context_path`` on first use (see :meth:`load`).
    context_offsets : ndarray (U + 1,)
        Utterance u owns context rows ``context_offsets[u]:context_offsets[u + 1]``.
    utterances : list of str (U,)
        Order of the utterances in ``context``.
    rate : float
        Motion frame rate in Hz (prosody resampled to it).
    model : MotionModel, optional
        The decomposition the motion curves come from.
    min_candidates : int
        With an emotion, :meth:`candidates` keeps that emotion's nodes only if at least this many.
    """

    def __init__(self, *, nodes, curves: dict[str, np.ndarray], offsets: np.ndarray,
                 context: dict[str, np.ndarray], context_offsets: np.ndarray, utterances: list[str],
                 rate: float, model: MotionModel | None = None, min_candidates: int = 10,
                 context_path: str | os.PathLike | None = None):
        if isinstance(nodes, dict):  # the columns (as :meth:`load` reads them): no DataFrame until asked
            self._nodes, self._columns = None, {c: np.asarray(v) for c, v in nodes.items()}
        else:
            self._nodes, self._columns = nodes, None
        self._curves = curves
        self.offsets = np.asarray(offsets, dtype=np.int64)
        self._context = context
        self._context_path = context_path
        if context is None and context_path is None:
            raise ValueError("give the context curves or the file to read them from")
        self.context_offsets = np.asarray(context_offsets, dtype=np.int64)
        self.utterances = list(utterances)
        self.rate = float(rate)
        self.model = model
        self.min_candidates = int(min_candidates)
        self.groups = tuple(g for g in GROUPS if g in curves)
        self.dims = {g: int(curves[g].shape[1]) for g in (*self.groups, PROSODY)}
        self.next_ = self.column("next").astype(np.int64)
        self.prev_ = self.column("prev").astype(np.int64)
        self.phone_ = self.column("phone").astype(object)
        self.emotion_ = self.column("emotion").astype(object)
        self.start_frame_ = self.column("start_frame").astype(np.int64)
        self.end_frame_ = self.column("end_frame").astype(np.int64)
        self._n = len(self.next_)
        # Vectorised lookups (Arrow-backed string columns are slow to iterate).
        row_of = {u: i for i, u in enumerate(self.utterances)}
        self.utt_row_ = np.array([row_of.get(u, -1) for u in self.column("utterance").tolist()],
                                 dtype=np.int64)
        if np.any(self.utt_row_ < 0):
            raise ValueError("node table names an utterance without context curves")
        self._cand_cache: dict = {}
        self._ends: dict = {}
        labels, codes = np.unique(self.column("phone").astype(str), return_inverse=True)
        codes = codes.reshape(-1)
        order = np.argsort(codes, kind="stable").astype(np.int64)
        cuts = np.searchsorted(codes[order], np.arange(1, len(labels)))
        self._by_phone = {str(p): ids for p, ids in zip(labels, np.split(order, cuts))}

    @property
    def nodes(self):
        """The node table as a DataFrame (:data:`COLUMNS`; built from the columns on first use)."""
        if self._nodes is None:
            import pandas as pd

            self._nodes = pd.DataFrame({c: self._columns[c] for c in COLUMNS if c in self._columns}
                                       | {c: v for c, v in self._columns.items() if c not in COLUMNS})
        return self._nodes

    def column(self, name: str) -> np.ndarray:
        """One node-table column as an array (N,): int32 numbers, or str objects."""
        if self._columns is not None:
            return self._columns[name]
        return self._nodes[name].to_numpy()

    # ------------------------------------------------------------- basic facts
    def __len__(self) -> int:
        return self._n

    @property
    def n_nodes(self) -> int:
        return self._n

    @property
    def phones_present(self) -> list[str]:
        """Phone labels that have at least one node, sorted."""
        return list(self._by_phone)

    def _group(self, group: str) -> str:
        if group not in self._curves:
            raise KeyError(f"unknown curve group {group!r}; known: {sorted(self._curves)}")
        return group

    def curve(self, group: str = "lips") -> np.ndarray:
        """All node rows of one group stacked, (total_frames, k); node i is ``offsets[i]:offsets[i+1]``."""
        return self._curves[self._group(group)]

    def motion(self, node_id: int, group: str = "lips") -> np.ndarray:
        """ICA coefficients (n_frames, k) of one node (a read-only view)."""
        a, b = self.offsets[node_id], self.offsets[node_id + 1]
        return self._curves[self._group(group)][a:b]

    def prosody(self, node_id: int) -> np.ndarray:
        """Prosody curve (n_frames, 9) of one node, at the motion frame rate."""
        return self.motion(node_id, PROSODY)

    def successor(self, node_id: int) -> int:
        """The next node of the same utterance, or -1."""
        return int(self.next_[node_id])

    def predecessor(self, node_id: int) -> int:
        """The previous node of the same utterance, or -1."""
        return int(self.prev_[node_id])

    def first_frames(self, group: str = "lips") -> np.ndarray:
        """(N, k): the first frame of every node (for vectorised jump costs)."""
        return self._end_rows(group)[0]

    def last_frames(self, group: str = "lips") -> np.ndarray:
        """(N, k): the last frame of every node."""
        return self._end_rows(group)[1]

    def _end_rows(self, group: str):
        if group not in self._ends:
            c = self._curves[self._group(group)]
            self._ends[group] = (np.ascontiguousarray(c[self.offsets[:-1]]),
                                 np.ascontiguousarray(c[self.offsets[1:] - 1]))
        return self._ends[group]

    # ------------------------------------------------------------- candidates
    def candidates(self, phone: str, emotion: str | None = None, *,
                   min_candidates: int | None = None) -> np.ndarray:
        """Node ids that can stand for ``phone`` (sorted int64 array, never empty).

        With an emotion: that emotion's nodes of the phone when there are at least
        ``min_candidates`` (default ``self.min_candidates``), else all nodes of the phone.
        A phone the graph lacks falls back to the nodes of its viseme class (a warning),
        and a viseme class it lacks to silence, then to every node.
        """
        phone = normalize_phone(phone)
        mc = self.min_candidates if min_candidates is None else int(min_candidates)
        key = (phone, emotion, mc)
        if key in self._cand_cache:
            return self._cand_cache[key]
        ids = self._by_phone.get(phone)
        if ids is None:
            vis = viseme_of(phone)
            same = [p for p in self._by_phone if viseme_of(p) == vis]
            if not same and SILENCE in self._by_phone:
                same = [SILENCE]
            ids = (np.sort(np.concatenate([self._by_phone[p] for p in same])) if same
                   else np.arange(len(self), dtype=np.int64))
            log.warning("phone %s is not in the graph: using %d nodes of %s", phone, len(ids),
                        "/".join(same) if same else "every phone")
        if emotion is not None:
            sel = ids[self.emotion_[ids] == emotion]
            if len(sel) >= mc:
                ids = sel
        self._cand_cache[key] = ids
        return ids

    def connected_pairs(self, phone_a: str, phone_b: str, emotion: str | None = None) -> np.ndarray:
        """Edges (a, next[a]) whose phones are ``phone_a`` then ``phone_b``: (K, 2) int64.

        With an emotion, pairs of that emotion come first (all pairs are returned).
        """
        a = self._by_phone.get(normalize_phone(phone_a), np.zeros(0, dtype=np.int64))
        a = a[self.next_[a] >= 0]
        b = self.next_[a]
        ok = self.phone_[b] == normalize_phone(phone_b)
        pairs = np.stack([a[ok], b[ok]], axis=1)
        if emotion is not None and len(pairs):
            pairs = pairs[np.argsort(self.emotion_[pairs[:, 0]] != emotion, kind="stable")]
        return pairs

    # ------------------------------------------------------------- context
    def load_context(self) -> None:
        """Read the context curves now (otherwise done on first use of a context accessor)."""
        if self._context is None:
            import h5py

            with h5py.File(self._context_path, "r") as f:
                self._context = {g: f["context"][g][()] for g in (*self.groups, PROSODY)}

    def _ctx(self, group: str) -> np.ndarray:
        self._group(group)
        if self._context is None:
            self.load_context()
        return self._context[group]

    def utterance_curve(self, utterance: str, group: str = "lips") -> np.ndarray:
        """Every frame (T, k) of one training utterance."""
        if getattr(self, "_utt_index", None) is None or len(self._utt_index) != len(self.utterances):
            self._utt_index = {u: i for i, u in enumerate(self.utterances)}
        u = self._utt_index.get(utterance)
        if u is None:
            raise ValueError(f"{utterance!r} is not an utterance of the graph")
        return self._ctx(group)[self.context_offsets[u]:self.context_offsets[u + 1]]

    def frames_before(self, node_id: int, n: int, group: str = "lips") -> np.ndarray:
        """Up to ``n`` frames (m, k), m <= n, that precede the node in its utterance (in time order)."""
        u = self.utt_row_[node_id]
        base = self.context_offsets[u]
        s = self.start_frame_[node_id]
        return self._ctx(group)[base + max(s - n, 0):base + s]

    def frames_after(self, node_id: int, n: int, group: str = "lips") -> np.ndarray:
        """Up to ``n`` frames (m, k), m <= n, that follow the node in its utterance."""
        u = self.utt_row_[node_id]
        base, stop = self.context_offsets[u], self.context_offsets[u + 1]
        e = base + self.end_frame_[node_id]
        return self._ctx(group)[e:min(e + n, stop)]

    def markers(self, node_id: int) -> dict[str, np.ndarray]:
        """Lips and upper-face markers (n_frames, n_g, 3) of one node, head coordinates, mm."""
        if self.model is None:
            raise RuntimeError("graph has no motion model")
        return {g: self.model.reconstruct_group(g, self.motion(node_id, g)) for g in ("lips", "upper")}

    # ------------------------------------------------------------- storage
    def save(self, path: str | os.PathLike) -> None:
        """Write ``path/nodes.parquet`` and ``path/curves.h5`` (the folder replaced atomically)."""
        import h5py
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = Path(path)
        if path.exists():
            other = sorted(p.name for p in path.iterdir() if p.name not in ("nodes.parquet", "curves.h5"))
            if other:
                raise InputError(path, f"folder holds other files ({other[0]}, ...): not replacing it")
        table = pa.Table.from_pandas(self.nodes[COLUMNS], schema=arrow_schema(), preserve_index=False)
        self.load_context()
        with atomic_dir(path) as tmp:
            pq.write_table(table, tmp / "nodes.parquet")
            with h5py.File(tmp / "curves.h5", "w") as f:
                f.attrs["format"] = FORMAT
                f.attrs["rate"] = self.rate
                f.attrs["n_nodes"] = len(self)
                f.attrs["min_candidates"] = self.min_candidates
                f.attrs["groups"] = json.dumps(list(self.groups))
                for name, arr in self._curves.items():
                    f.create_dataset(name, data=arr)
                f.create_dataset("offsets", data=self.offsets)
                c = f.create_group("context")
                for name, arr in self._context.items():
                    c.create_dataset(name, data=arr)
                c.create_dataset("offsets", data=self.context_offsets)
                c.create_dataset("utterances", data=np.array(self.utterances, dtype=h5py.string_dtype()))
                if self.model is not None:
                    m = f.create_group("model")
                    for k, v in self.model.to_arrays().items():
                        if v.dtype.kind == "U":
                            v = np.array(v.tolist(), dtype=h5py.string_dtype()) if v.ndim else str(v.item())
                        m.create_dataset(k, data=v)

    @classmethod
    def load(cls, path: str | os.PathLike, model_path: str | os.PathLike | None = None, *,
             min_candidates: int | None = None, lazy_context: bool = True) -> AnimeGraph:
        """Read a graph written by :meth:`save`.

        Parameters
        ----------
        path : folder with ``nodes.parquet`` and ``curves.h5``.
        model_path : an ``.npz`` motion model to use instead of the one stored in the graph.
        min_candidates : overrides the stored emotion-preference threshold.
        lazy_context : read the context curves (every frame of every utterance, a second copy
            of the node curves) only when a context accessor first needs them; False reads
            them now. Keeps loading fast and memory low when only node curves are used.
        """
        import h5py

        path = Path(path)
        nodes_path, curves_path = path / "nodes.parquet", path / "curves.h5"
        for p in (nodes_path, curves_path):
            if not p.exists():
                raise InputError(p, "missing: not an Anime Graph folder")
        nodes = read_node_columns(nodes_path)
        from animepipe.checks import reading, require_finite

        with reading(curves_path, "Anime Graph curves"), h5py.File(curves_path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise InputError(curves_path,
                                 f"not an Anime Graph curves file ({f.attrs.get('format')!r})")
            groups = json.loads(f.attrs["groups"])
            curves = {g: f[g][()] for g in (*groups, PROSODY)}
            offsets = f["offsets"][()]
            context = None if lazy_context else {g: f["context"][g][()] for g in (*groups, PROSODY)}
            context_offsets = f["context/offsets"][()]
            utterances = [s.decode() if isinstance(s, bytes) else s for s in f["context/utterances"][()]]
            rate = float(f.attrs["rate"])
            mc = int(f.attrs.get("min_candidates", 10)) if min_candidates is None else int(min_candidates)
            model = (MotionModel.from_arrays(f["model"], source=curves_path)
                     if "model" in f and model_path is None else None)
        require_finite(curves_path, "the Anime Graph's curves", curves)
        n_nodes = len(nodes["node_id"])
        if len(offsets) != n_nodes + 1:
            raise InputError(curves_path, f"{len(offsets) - 1} curve spans for {n_nodes} nodes")
        if model_path is not None:
            model = MotionModel.load(model_path)
        return cls(nodes=nodes, curves=curves, offsets=offsets, context=context,
                   context_offsets=context_offsets, utterances=utterances, rate=rate, model=model,
                   min_candidates=mc, context_path=curves_path)


def read_node_columns(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The node table of ``path`` (``nodes.parquet``) as columns, {name: (N,) array}: int32
    numbers and str objects, in :data:`COLUMNS` order.

    Parsing Parquet needs pyarrow (and a DataFrame pandas), a third of a second of imports
    in a process that only synthesizes; so the columns are derived once per version of the
    file and kept as an ``.npz`` (no pickle) in :func:`animepipe.cache.cache_dir`, named by the
    file's sha256 (:func:`animepipe.database.manifest.cached_sha256`, itself cached by size,
    mtime and inode): a stale entry cannot be read, an unreadable or unwritable cache is
    skipped (the file is parsed).

    Raises
    ------
    InputError
        The file cannot be read as a node table, or lacks a column.
    """
    from animepipe.cache import cache_dir
    from animepipe.database.manifest import cached_sha256

    path = Path(path)
    try:
        cache = cache_dir() / f"nodes-{NODES_CACHE_VERSION}-{cached_sha256(path)}.npz"
    except OSError as exc:
        raise InputError(path, f"cannot read node table: {exc}") from None
    try:
        with np.load(cache, allow_pickle=False) as z:
            if sorted(z.files) == sorted(COLUMNS):
                return {c: (z[c].astype(object) if c in _STR_COLUMNS else z[c]) for c in COLUMNS}
    except (OSError, ValueError, KeyError):
        pass
    cols = _parse_node_table(path)
    try:
        from animepipe.atomic import atomic_path

        cache.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cache, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **{c: (v.astype(str) if c in _STR_COLUMNS else v) for c, v in cols.items()})
    except OSError as exc:  # a read-only home: parsed again next time
        log.debug("node table cache %s not written: %s", cache, exc)
    return cols


#: bump when :func:`read_node_columns`'s cached form changes
NODES_CACHE_VERSION = 1


def _parse_node_table(path: Path) -> dict[str, np.ndarray]:
    """The node table's columns read with pyarrow (see :func:`read_node_columns`)."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for broken files
        raise InputError(path, f"cannot read node table: {exc}") from None
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(path, f"node table lacks columns {missing}")
    out = {}
    for c in COLUMNS:
        col = table.column(c)
        if c in _INT_COLUMNS:
            out[c] = col.to_numpy().astype(np.int32)
        else:
            out[c] = np.array([("" if v is None else str(v)) for v in col.to_pylist()], dtype=object)
    return out


# --------------------------------------------------------------------------- building
def without_nodes(graph: AnimeGraph, drop: np.ndarray) -> AnimeGraph:
    """The graph less the nodes where ``drop`` (N,) is True (edges renumbered; context kept).

    How a leave-one-sentence-out database is made without rebuilding the graph.
    """
    keep = ~np.asarray(drop, dtype=bool)
    new = np.cumsum(keep) - 1
    nodes = graph.nodes.loc[keep].reset_index(drop=True).copy()
    for col in ("prev", "next"):
        x = nodes[col].to_numpy(dtype=np.int64)
        nodes[col] = np.where(x >= 0, new[np.maximum(x, 0)], -1)
    nodes["node_id"] = np.arange(len(nodes))
    lengths = np.diff(graph.offsets)
    rows = np.repeat(keep, lengths)
    curves = {g: graph.curve(g)[rows] for g in (*graph.groups, "prosody")}
    offsets = np.concatenate([[0], np.cumsum(lengths[keep])])
    graph.load_context()
    context = {g: np.concatenate([graph.utterance_curve(u, g) for u in graph.utterances])
               for g in (*graph.groups, "prosody")}
    return AnimeGraph(nodes=nodes, curves=curves, offsets=offsets, context=context,
                      context_offsets=graph.context_offsets, utterances=graph.utterances, rate=graph.rate,
                      model=graph.model, min_candidates=graph.min_candidates)


def _meta(sheet: pd.DataFrame, utt: str) -> dict:
    rows = sheet.loc[sheet["utterance"] == utt]
    if rows.empty:
        raise InputError(None, f"utterance {utt!r} is not in the session sheet")
    r = rows.iloc[0]
    return {"sentence": str(r["sentence"]), "take": int(r["take"]), "emotion": str(r["emotion"])}


def build_graph(*, tracks: dict[str, Track], phones: dict[str, pd.DataFrame],
                prosody: dict[str, np.ndarray], sheet: pd.DataFrame, model: MotionModel,
                prosody_rate: float | dict[str, float] | None = None,
                min_candidates: int = 10) -> AnimeGraph:
    """Build the Anime Graph from training utterances.

    Parameters
    ----------
    tracks : dict utterance -> Track
        Cleaned tracks (head coordinates, ``head`` set).
    phones : dict utterance -> DataFrame
        Phone tables (``index, phone, start, end, word``; seconds).
    prosody : dict utterance -> ndarray (n, 9)
        RASTA-PLP features of each utterance.
    sheet : DataFrame
        Session sheet (``utterance, sentence, take, emotion``).
    model : MotionModel
        Fitted decomposition; node motion is its ``transform`` of each track.
    prosody_rate : float or dict utterance -> float, optional
        Sampling rate of ``prosody`` (default: the track's frame rate); resampled to it.
    min_candidates : int
        Stored with the graph (see :meth:`AnimeGraph.candidates`).

    Utterances come in session-sheet order; nodes of one utterance are consecutive, in time order.
    """
    order = [u for u in sheet["utterance"] if u in tracks]
    extra = sorted(set(tracks) - set(order))
    if extra:
        raise InputError(None, f"utterance {extra[0]!r} is not in the session sheet")
    if not order:
        raise InputError(None, "no training utterances for the graph")
    rates = {float(tracks[u].rate) for u in order}
    if len(rates) != 1:
        raise InputError(None, f"tracks have different frame rates {sorted(rates)}")
    rate = rates.pop()
    node_parts = {k: [] for k in (*GROUPS, PROSODY)}
    ctx_parts = {k: [] for k in (*GROUPS, PROSODY)}
    cols = {c: [] for c in COLUMNS}
    ctx_lengths, lengths = [], []
    n = 0
    poses = dict(zip(order, _head_params_many([tracks[u] for u in order])))
    for utt in progress(order, desc="graph", unit="utterances"):
        track = tracks[utt]
        if utt not in phones:
            raise InputError(None, f"utterance {utt!r} has no phone table")
        if utt not in prosody:
            raise InputError(None, f"utterance {utt!r} has no prosody")
        meta = _meta(sheet, utt)
        ph = phones[utt].sort_values("start", kind="stable").reset_index(drop=True)
        if ph.empty:
            raise InputError(None, f"utterance {utt!r} has an empty phone table")
        coeffs = model.transform(track, head_params=poses[utt])
        for g in GROUPS:
            if not np.isfinite(coeffs[g]).all():
                log.warning("%s: %s motion has gaps; filled by interpolation", utt, g)
                coeffs[g] = interp_gaps(coeffs[g])
        feats = np.asarray(prosody[utt], dtype=np.float64)
        if feats.ndim != 2 or feats.shape[1] != N_PROSODY or len(feats) == 0:
            raise InputError(None, f"utterance {utt!r}: prosody must be (n, {N_PROSODY}), got {feats.shape}")
        prate = prosody_rate.get(utt, rate) if isinstance(prosody_rate, dict) else (prosody_rate or rate)
        coeffs[PROSODY] = interp_gaps(resample_curve(feats, rate_from=float(prate), rate_to=rate,
                                                   n_frames=track.n_frames))
        s, e = phone_frames(ph["start"].to_numpy(), ph["end"].to_numpy(), rate=rate, n_frames=track.n_frames)
        p = len(ph)
        ids = np.arange(n, n + p)
        for c, v in (("node_id", ids), ("utterance", [utt] * p), ("sentence", [meta["sentence"]] * p),
                     ("take", np.full(p, meta["take"])), ("emotion", [meta["emotion"]] * p),
                     ("index", ph["index"].to_numpy() if "index" in ph else np.arange(p)),
                     ("phone", [normalize_phone(str(x)) for x in ph["phone"]]),
                     ("word", ph["word"].fillna("").astype(str).tolist() if "word" in ph else [""] * p),
                     ("start_frame", s), ("end_frame", e), ("n_frames", e - s),
                     ("prev", np.concatenate([[-1], ids[:-1]])), ("next", np.concatenate([ids[1:], [-1]]))):
            cols[c].append(v)
        rowsel = np.concatenate([np.arange(a, b) for a, b in zip(s, e)])
        for k in node_parts:
            node_parts[k].append(coeffs[k][rowsel])
            ctx_parts[k].append(coeffs[k])
        lengths.append(e - s)
        ctx_lengths.append(track.n_frames)
        n += p
    import pandas as pd

    nodes = pd.DataFrame({c: (np.concatenate(v).astype(np.int32) if c in _INT_COLUMNS
                              else [x for part in v for x in part]) for c, v in cols.items()})
    offsets = np.concatenate([[0], np.cumsum(np.concatenate(lengths))]).astype(np.int64)
    context_offsets = np.concatenate([[0], np.cumsum(ctx_lengths)]).astype(np.int64)
    curves = {k: np.ascontiguousarray(np.concatenate(v, axis=0)) for k, v in node_parts.items()}
    context = {k: np.ascontiguousarray(np.concatenate(v, axis=0)) for k, v in ctx_parts.items()}
    log.info("Anime Graph: %d nodes from %d utterances, %d node frames, %d phones", len(nodes), len(order),
             offsets[-1], nodes["phone"].nunique())
    return AnimeGraph(nodes=nodes, curves=curves, offsets=offsets, context=context,
                      context_offsets=context_offsets, utterances=order, rate=rate, model=model,
                      min_candidates=min_candidates)
