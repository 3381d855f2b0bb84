"""Loading and validating the workflow config and the session sheet against the package's schemas.

The schemas are package data (``animepipe/schemas/``, also reachable as the checkout's top-level
``data_schemas/``), read through :mod:`importlib.resources` so an installed wheel finds them.
"""

from __future__ import annotations

import fnmatch
import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

from animepipe.errors import InputError

#: the package's schema folder (``animepipe/schemas``), a Traversable
SCHEMAS = resources.files("animepipe") / "schemas"


def load_schema(name: str) -> dict:
    """A JSON schema of the package's ``schemas/`` (``{name}.schema.json`` or ``.yaml``)."""
    for ext in (".json", ".yaml"):
        p = SCHEMAS / f"{name}.schema{ext}"
        if p.is_file():
            text = p.read_text(encoding="utf-8")
            if ext == ".json":
                return json.loads(text)
            import yaml

            return yaml.safe_load(text)
    raise FileNotFoundError(f"no schema {name!r} in the package's schemas")


def validate(data: Any, schema_name: str, *, source: str | os.PathLike, set_defaults: bool = True) -> Any:
    """Validate ``data`` against a schema, filling defaults; InputError names the bad field."""
    import jsonschema

    schema = load_schema(schema_name)
    validator_cls = jsonschema.validators.validator_for(schema)
    if set_defaults:
        validator_cls = _with_defaults(validator_cls)
    errors = sorted(validator_cls(schema).iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        where = "/".join(str(p) for p in e.absolute_path) or "(top level)"
        raise InputError(source, f"{where}: {e.message}")
    return data


def _with_defaults(cls):
    validate_props = cls.VALIDATORS["properties"]

    def set_defaults(validator, properties, instance, schema):
        if isinstance(instance, dict):
            for prop, sub in properties.items():
                if "default" in sub and prop not in instance:
                    instance[prop] = json.loads(json.dumps(sub["default"]))
        yield from validate_props(validator, properties, instance, schema)

    import jsonschema

    return jsonschema.validators.extend(cls, {"properties": set_defaults})


def load_config(path: str | os.PathLike | None = None) -> dict:
    """Read and validate a config YAML file (defaults filled in).

    Without a path, the package's default config: every key at its schema default (the
    workflow's ``config/config.yaml`` spells the same stages for users to edit).
    """
    if path is None:
        return validate({}, "config", source="(default config)")
    import yaml

    try:
        cfg = yaml.safe_load(Path(path).read_text()) or {}
    except UnicodeDecodeError:
        raise InputError(path, "cannot read config: not UTF-8 text") from None
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(path, f"cannot read config: {exc}") from None
    return validate(cfg, "config", source=path)


def marker_groups(cfg: dict, labels: list[str]) -> dict[str, list[str]]:
    """Resolve the config's marker groups against a file's labels.

    Entries of ``cfg["markers"][group]`` are exact labels or fnmatch patterns (``LIP_*``).
    An exact label the file lacks, or a pattern that matches nothing, raises KeyError with
    the name. Labels keep the file's order.
    """
    out: dict[str, list[str]] = {}
    for group, entries in cfg["markers"]["groups"].items():
        chosen: list[str] = []
        for entry in entries:
            if any(ch in entry for ch in "*?["):
                hits = fnmatch.filter(labels, entry)
                if not hits:
                    raise KeyError(f"pattern {entry!r} of group {group!r} matches no marker")
            elif entry in labels:
                hits = [entry]
            else:
                raise KeyError(f"marker {entry!r} of group {group!r}")
            chosen.extend(h for h in hits if h not in chosen)
        order = {n: i for i, n in enumerate(labels)}
        out[group] = sorted(chosen, key=order.__getitem__)
    return out
