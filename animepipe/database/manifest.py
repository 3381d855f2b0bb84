"""A built database describes itself: ``R/manifest.json``.

The manifest holds

- ``format``: :data:`FORMAT`, the layout of the manifest and of the model files it lists; a
  database of another format is refused (rebuild it);
- ``package``/``version``: the animepipe that wrote it;
- ``config``: the effective config the database was built under (every section, defaults
  filled), and ``settings``: the typed settings of every registered stage
  (:data:`animepipe.params.SECTIONS`) derived from it;
- ``files``: per model file (:data:`animepipe.layout.DATABASE_FILES` keys) its path relative to
  the database folder, size in bytes and sha256.

Readers (:meth:`animepipe.synthesis.synthesize.Database.load`, and through it ``render``,
``export`` and ``classify`` with ``--db``) take their settings from ``config``; an explicit
override (``--config``, ``--set``) is merged over it key by key (:func:`merge`). A setting
that a learned model was trained under (:data:`TRAINED_UNDER`) may not be changed by an
override while that model is applied: :func:`check_overrides` refuses with one line naming
the setting, since applying the model silently to other inputs would give motion nobody
evaluated. The manifest is only as good as its copy of the files, so the whole folder (or a
copy of its model files) can be moved anywhere.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from animepipe.atomic import write_text
from animepipe.errors import InputError
from animepipe.layout import DATABASE_FILES, Layout

log = logging.getLogger(__name__)

#: version of the manifest and model-file layout this package reads and writes
FORMAT = 1

#: a learned model -> the config settings (dotted prefixes) it was trained under, with the
#: ones that do not change what it learned from
TRAINED_UNDER: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # the graph's prosody curves were computed with these settings: new audio's must match
    "curves": (("prosody",), ()),
    "smoother": (("synthesis.smoothing",), ()),
    # learned from leave-one-sentence-out synthesis with the whole synthesis section
    "refiner": (("synthesis", "prosody"),
                ("synthesis.refine.enabled", "synthesis.baselines", "synthesis.evaluate")),
}


def package_version() -> str:
    """The installed animepipe's version (the package's ``__version__``)."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("animepipe")
    except (ImportError, PackageNotFoundError):  # a source checkout on PYTHONPATH
        import animepipe

        return str(getattr(animepipe, "__version__", "unknown"))


def sha256(path: str | os.PathLike, *, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def cached_sha256(path: str | os.PathLike) -> str:
    """:func:`sha256` of a file, hashed once per version of it (:mod:`animepipe.cache`, keyed by
    the resolved path, size, modification time in ns and inode): a database opened again is not
    read whole again. A file rewritten in place keeps neither its mtime nor its inode, so it is
    hashed again; only a deliberate rewrite that restores size, mtime and inode would escape."""
    from animepipe.cache import cached

    p = Path(path).resolve()
    st = p.stat()
    key = {"path": str(p), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns, "inode": st.st_ino}
    return cached("sha256", key, lambda: sha256(p))


def stage_settings(config: Mapping | None) -> dict[str, Any]:
    """Typed settings of every registered stage (:data:`animepipe.params.SECTIONS`) in ``config``."""
    from animepipe.params import registered, settings_of

    return {name: settings_of(cls, config) for name, cls in sorted(registered().items())}


def build_manifest(db_dir: str | os.PathLike, *, config: Mapping, files: Iterable[str] | None = None) -> dict:
    """The manifest of the database in ``db_dir`` (not written).

    Parameters
    ----------
    db_dir : path-like
        The database folder (a results folder, or a copy of its model files).
    config : mapping
        The effective config the database was built under (defaults filled).
    files : iterable of str, optional
        :data:`DATABASE_FILES` keys to list (each must exist); default: every one present.
    """
    lay = Layout(db_dir)
    keys = list(files) if files is not None else [k for k in DATABASE_FILES if Path(lay.db(k)).exists()]
    listed = {}
    for k in keys:
        if k not in DATABASE_FILES:
            raise InputError(None, f"unknown database file {k!r}; known: {', '.join(DATABASE_FILES)}")
        p = Path(lay.db(k))
        if not p.is_file():
            raise InputError(p, "missing: cannot describe a database without it")
        listed[k] = {"path": DATABASE_FILES[k], "bytes": p.stat().st_size, "sha256": sha256(p)}
    if "nodes" not in listed or "curves" not in listed:
        raise InputError(Path(db_dir) / "graph", "no Anime Graph here (build the database first)")
    cfg = json.loads(json.dumps(dict(config)))
    out = {"format": FORMAT, "package": "animepipe", "version": package_version(), "config": cfg,
           "settings": stage_settings(cfg), "files": listed}
    record = emotion_classifier_record(cfg)
    if record is not None:
        out["emotion_classifier"] = record
    return out


def emotion_classifier_record(config: Mapping) -> dict | None:
    """The shipped real-speech emotion model a database built under ``config`` synthesizes with
    (source, sha256, path), or None when its synthesis uses the database's own classifier.

    The package's model, not a file of the database: the manifest records it so that a clip can
    name it, and the workflow reruns the manifest when it changes."""
    if ((config.get("synthesis") or {}).get("emotion_classifier", "real_speech")) != "real_speech":
        return None
    from importlib.resources import as_file

    from animepipe.emotion.real import shipped_model_path

    with as_file(shipped_model_path()) as model:
        return {"source": "real_speech", "sha256": sha256(model),
                "path": "animepipe/emotion/data/real_speech.npz"}


def write_manifest(db_dir: str | os.PathLike, *, config: Mapping, files: Iterable[str] | None = None,
                   output: str | os.PathLike | None = None) -> dict:
    """Write ``db_dir/manifest.json`` (or ``output``) atomically; returns the manifest."""
    man = build_manifest(db_dir, config=config, files=files)
    write_text(output or Layout(db_dir).manifest, json.dumps(man, indent=1, sort_keys=True) + "\n")
    return man


def read_manifest(db_dir: str | os.PathLike) -> dict | None:
    """The manifest of ``db_dir``, or None when it has none.

    Raises
    ------
    InputError
        Unreadable, or of another format than :data:`FORMAT`.
    """
    p = Path(Layout(db_dir).manifest)
    if not p.exists():
        return None
    try:
        man = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(p, f"not a database manifest: {exc}") from None
    if not isinstance(man, dict) or not isinstance(man.get("files"), dict) or "config" not in man:
        raise InputError(p, "not a database manifest (no files or config)")
    if man.get("format") != FORMAT:
        raise InputError(p, f"database format {man.get('format')!r} (animepipe {man.get('version', '?')}); "
                            f"this animepipe {package_version()} reads format {FORMAT}: rebuild the database")
    return man


def verify(db_dir: str | os.PathLike, man: Mapping) -> None:
    """Check that every file the manifest lists is there with its recorded size and sha256.

    Raises
    ------
    InputError
        Naming the first file that is missing, changed or damaged.
    """
    for key, rec in man["files"].items():
        p = Path(db_dir, rec.get("path", DATABASE_FILES.get(key, key)))
        if not p.is_file():
            raise InputError(p, "missing: the database's manifest lists it (rebuild or restore the database)")
        if p.stat().st_size != rec.get("bytes") or cached_sha256(p) != rec.get("sha256"):
            raise InputError(p, "changed or damaged since the database's manifest was written "
                                "(sha256 differs): rebuild the database or restore the file")


def merge(base: Mapping | None, override: Mapping | None) -> dict:
    """``override`` merged over ``base`` key by key (nested mappings merged, anything else replaced)."""
    out = json.loads(json.dumps(dict(base or {})))
    for k, v in (override or {}).items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = json.loads(json.dumps(v)) if isinstance(v, (dict, list, tuple)) else v
    return out


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> value of every leaf of a nested mapping (lists are leaves)."""
    if not isinstance(cfg, Mapping):
        return {prefix: cfg}
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def changed_settings(base: Mapping, effective: Mapping) -> dict[str, tuple[Any, Any]]:
    """Dotted setting -> (base value, effective value) for every leaf that differs."""
    a = flatten(json.loads(json.dumps(dict(base))))
    b = flatten(json.loads(json.dumps(dict(effective))))
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def _under(key: str, prefixes: Iterable[str]) -> bool:
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def check_overrides(trained: Mapping, effective: Mapping, *,
                    applied: Mapping[str, str | os.PathLike]) -> None:
    """Refuse a request that changes a setting a learned model it applies was trained under.

    Parameters
    ----------
    trained : mapping
        The config the database was built under (the manifest's).
    effective : mapping
        The config of the request (``trained`` with its overrides merged).
    applied : mapping
        :data:`TRAINED_UNDER` key -> the model's file, for each model the request applies.

    Raises
    ------
    InputError
        Naming the model file and the first such setting.
    """
    changes = changed_settings(trained, effective)
    for model, path in applied.items():
        prefixes, free = TRAINED_UNDER.get(model, ((), ()))
        for key, (old, new) in changes.items():
            if _under(key, prefixes) and not _under(key, free):
                raise InputError(path, f"trained under {key} = {json.dumps(old)}; this request sets "
                                       f"{json.dumps(new)}: rebuild the database with it, or keep it")


def parse_set(items: Iterable[str]) -> dict:
    """``--set section.key=value`` items (value as YAML) as a nested override mapping."""
    import yaml

    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise InputError(None, f"--set {item!r}: expected section.key=value")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise InputError(None, f"--set {item!r}: {exc}") from None
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise InputError(None, f"--set {item!r}: {p} is set to a value and a section")
        node[parts[-1]] = value
    return out


def read_overrides(path: str | os.PathLike | None, sets: Iterable[str] = ()) -> dict:
    """The settings a request names explicitly: a config file's own keys (no defaults filled),
    then ``--set`` items over them."""
    import yaml

    over: dict = {}
    if path:
        try:
            over = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
        except UnicodeDecodeError:
            raise InputError(path, "cannot read config: not UTF-8 text") from None
        except (OSError, yaml.YAMLError) as exc:
            raise InputError(path, f"cannot read config: {exc}") from None
        if not isinstance(over, dict):
            raise InputError(path, "a config is a mapping")
    return merge(over, parse_set(sets))


def database_settings(db_dir: str | os.PathLike, man: Mapping | None) -> tuple[dict, str]:
    """The config a database was built under and where it came from.

    With a manifest, its ``config``. Without one (a database from before manifests, or one
    assembled by hand such as the tests' small ones): ``db_dir/config.yaml`` when present
    (the workflow writes its effective config there), else the code's defaults; both with a
    warning, since neither is tied to the model files.

    Returns
    -------
    (dict, str)
        The config, and ``"manifest"``, ``"config.yaml"`` or ``"defaults"``.
    """
    if man is not None:
        return dict(man["config"]), "manifest"
    cfg_path = Path(Layout(db_dir).config)
    if cfg_path.exists():
        from animepipe.config import load_config

        log.warning("%s: no manifest.json: settings from %s, model files unverified", db_dir, cfg_path)
        return load_config(cfg_path), "config.yaml"
    log.warning("%s: no manifest.json and no config.yaml: the code's default settings", db_dir)
    return {}, "defaults"


def request_config(db_dir: str | os.PathLike, config: str | os.PathLike | None = None,
                   sets: Iterable[str] = ()) -> dict:
    """The whole config of a command that opens a database (``render``, ``export``, ``classify``
    with ``--db``): the database's settings (its manifest checked first), with the keys that
    ``config`` and ``sets`` name explicitly merged over them, validated against the schema.
    """
    from animepipe.config import validate

    man = read_manifest(db_dir)
    if man is not None:
        verify(db_dir, man)
    base, _ = database_settings(db_dir, man)
    cfg = merge(base, read_overrides(config, sets))
    if "markers" in cfg:  # a database described by its config (not the code's defaults alone)
        cfg = validate(cfg, "config", source=config or Layout(db_dir).manifest)
    return cfg
