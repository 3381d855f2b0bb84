"""Stage settings as typed, frozen dataclasses: the only place the code keeps a default.

Each stage declares one :class:`Params` subclass for its config section and registers it with
:func:`section`::

    @section("clean")
    @dataclass(frozen=True)
    class CleanParams(Params):
        lowpass_hz: float = 12.0

``CleanParams.from_config(cfg)`` reads the section (a whole config, or the section itself),
nested dataclasses from nested mappings; an unknown key is an :class:`InputError` naming it.
The config schema's defaults are checked against these classes by a test
(``tests/test_params.py``), so the two can never disagree.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, ClassVar, Self

from animepipe.errors import InputError

#: config section -> its Params class
SECTIONS: dict[str, type[Params]] = {}

#: the modules whose import registers a section's class (:func:`registered` imports them all)
MODULES: tuple[str, ...] = (
    "animepipe.capture.clean.pipeline",
    "animepipe.capture.video.corpus",
    "animepipe.speech.forced",
    "animepipe.speech.prosody",
    "animepipe.synthesis.params",
    "animepipe.emotion.classify",
    "animepipe.render.params",
    "animepipe.export",
)


def registered() -> dict[str, type[Params]]:
    """Every registered section's class (:data:`SECTIONS`, after importing :data:`MODULES`)."""
    import importlib

    for m in MODULES:
        importlib.import_module(m)
    return SECTIONS


def settings_of(cls: type, config: dict | None) -> dict[str, Any]:
    """The plain settings mapping of section class ``cls`` under a whole ``config``."""
    if issubclass(cls, Params):
        return cls.from_config(dict(config or {}), whole=True).to_dict()
    return _plain(dataclasses.asdict(cls.from_config(dict(config or {}))))  # e.g. CleanParams


def section(name: str):
    """Class decorator: register a Params class as the settings of config section ``name``."""

    def wrap(cls):
        cls.SECTION = name
        SECTIONS[name] = cls
        return cls

    return wrap


@dataclasses.dataclass(frozen=True)
class Params:
    """Base of stage settings: construction from config mappings and back."""

    SECTION: ClassVar[str | None] = None

    @classmethod
    def from_config(cls, cfg: dict | None = None, *, source: str = "config",
                    whole: bool | None = None) -> Self:
        """Settings from a config (or from the section mapping itself).

        Parameters
        ----------
        cfg : dict or None
            A whole config holding this class's section, or the section's mapping. ``None``:
            the defaults.
        source : str
            Named in errors (a file path, usually).
        whole : bool, optional
            Whether ``cfg`` is a whole config; by default, when it has the section as a key.
        """
        if cfg is None:
            return cls()
        if isinstance(cfg, cls):
            return cfg
        if whole is None:
            whole = cls.SECTION is not None and isinstance(cfg.get(cls.SECTION), dict)
        sec = cfg.get(cls.SECTION, {}) if whole else cfg
        return cls._build(sec or {}, source=source, where=cls.SECTION or cls.__name__)

    @classmethod
    def _build(cls, sec: dict, *, source: str, where: str) -> Self:
        if not isinstance(sec, dict):
            raise InputError(source, f"{where}: expected a mapping, got {type(sec).__name__}")
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in sec.items():
            if key not in fields:
                raise InputError(source, f"{where}: unknown setting {key!r}")
            sub = _params_type(hints.get(key))
            if sub is not None and isinstance(value, dict):
                value = sub._build(value, source=source, where=f"{where}.{key}")
            elif isinstance(value, list):
                value = tuple(value)
            kwargs[key] = value
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able mapping (tuples as lists, nested Params as mappings)."""
        return _plain(dataclasses.asdict(self))

    def replace(self, **changes: Any) -> Self:
        return dataclasses.replace(self, **changes)


def known_fields(cls: type, sec: dict) -> dict[str, Any]:
    """The entries of ``sec`` that are fields of the dataclass ``cls``: for settings classes that
    share one config section (``clean`` holds both the ingest and the cleaning settings), each
    takes its own keys and leaves the others'."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in sec.items() if k in names}


def _params_type(hint: Any) -> type[Params] | None:
    for t in (hint, *typing.get_args(hint)):
        if isinstance(t, type) and issubclass(t, Params):
            return t
    return None


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
