"""Settings in one place: every registered stage's Params class against the config schema.

For each class in :data:`animepipe.params.SECTIONS` (after importing
:data:`animepipe.params.MODULES`, so other stages' classes join by adding their module there)
the schema's defaults (``data_schemas/config.schema.yaml``, nested sections included) equal
the dataclass defaults, and neither knows a key the other lacks.
"""

from __future__ import annotations

import dataclasses
import typing

import pytest

from animepipe.config import load_config, load_schema
from animepipe.params import SECTIONS, Params, registered, settings_of

registered()

#: sections whose schema keys are shared with a class that is not the section's own:
#: section -> {module:Class} whose fields also live there (and their fields that live elsewhere)
SHARED: dict[str, dict[str, set[str]]] = {
    "clean": {"animepipe.capture.ingest:IngestParams": {"max_gap_share"}},  # that one is under markers
}


def _shared_fields(name: str) -> set[str]:
    import importlib

    out: set[str] = set()
    for spec, elsewhere in SHARED.get(name, {}).items():
        mod, cls = spec.split(":")
        out |= {f.name for f in dataclasses.fields(getattr(importlib.import_module(mod), cls))} - elsewhere
    return out


def _params_type(hint) -> type | None:
    for t in (hint, *typing.get_args(hint)):
        if isinstance(t, type) and dataclasses.is_dataclass(t):
            return t
    return None


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc]


def _plain(x):
    if isinstance(x, Params):
        return x.to_dict()
    if dataclasses.is_dataclass(x):
        return _plain(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _compare(cls: type, schema: dict, where: str, *, extra: set[str] = frozenset()) -> list[str]:
    """Disagreements between a dataclass and its schema object, as readable lines."""
    problems = []
    props = schema.get("properties", {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in sorted(set(props) - set(fields) - set(extra)):
        problems.append(f"{where}.{key}: in the schema, not in {cls.__name__}")
    for key, f in fields.items():
        if key not in props:
            problems.append(f"{where}.{key}: in {cls.__name__}, not in the schema")
            continue
        sub = _params_type(hints.get(key))
        if sub is not None and props[key].get("type") == "object" and "properties" in props[key]:
            problems += _compare(sub, props[key], f"{where}.{key}")
            if props[key].get("default", {}) != {}:
                problems.append(f"{where}.{key}: the schema's default of a section must be {{}}")
            continue
        if "default" not in props[key]:
            problems.append(f"{where}.{key}: the schema gives no default ({cls.__name__}: {_default(f)!r})")
            continue
        code, schema_default = _plain(_default(f)), props[key]["default"]
        if code != schema_default:
            problems.append(f"{where}.{key}: schema default {schema_default!r}, {cls.__name__} {code!r}")
    return problems


@pytest.mark.parametrize("name", sorted(SECTIONS))
def test_schema_defaults_are_the_dataclass_defaults(name):
    schema = load_schema("config")["properties"]
    assert name in schema, f"section {name!r} is registered but not in the config schema"
    problems = _compare(SECTIONS[name], schema[name], name, extra=_shared_fields(name))
    assert not problems, "\n".join(problems)


def test_the_synthesis_side_is_registered():
    # the classes this test must see; other stages add theirs through animepipe.params.MODULES
    assert {"synthesis", "video", "clean"} <= set(SECTIONS)


@pytest.mark.parametrize("name", sorted(SECTIONS))
def test_the_workflow_config_builds_every_section(name):
    # config/config.yaml (defaults filled by the schema) is a valid source of every class
    cfg = load_config()
    assert isinstance(settings_of(SECTIONS[name], cfg), dict)


def test_unknown_and_nested_keys():
    from animepipe.errors import InputError
    from animepipe.synthesis.params import SynthesisParams

    p = SynthesisParams.from_config({"synthesis": {"search": {"weights": [1, 2, 3]}, "average_n": 3}})
    assert p.search.weights == (1, 2, 3) and p.average_n == 3 and p.search.method == "exact"
    with pytest.raises(InputError, match=r"synthesis\.search: unknown setting 'wieghts'"):
        SynthesisParams.from_config({"synthesis": {"search": {"wieghts": [1, 2, 3]}}})
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.average_n = 1  # type: ignore[misc]


def test_the_synthesis_whitelists_are_the_schemas_enums():
    from animepipe.synthesis import postprocess, search

    syn = load_schema("config")["properties"]["synthesis"]["properties"]
    sp = syn["search"]["properties"]
    assert tuple(sp["method"]["enum"]) == search.METHODS
    assert tuple(sp["jump_metric"]["enum"]) == search.JUMP_METRICS
    assert tuple(sp["rank"]["enum"]) == search.RANKS
    assert tuple(syn["warp"]["enum"]) == postprocess.WARPS
