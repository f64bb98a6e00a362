"""Load an :class:`EngineConfig` from a YAML preset plus ``key=value`` overrides.

Every defect becomes one line naming its source (the file, or ``override``) and the dotted
key, collected in :class:`ConfigError`. ``config_hash`` gives a section's cache-key part.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from engine.errors import EgoEngineError

from .models import EngineConfig

OVERRIDE = "override"  # source label of problems caused by a key=value override
_Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)


class ConfigError(EgoEngineError):
    """Invalid configuration; ``problems`` holds one human-readable line per defect."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems: list[str] = list(problems)
        super().__init__("\n".join(self.problems))


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` / ``5E2`` as floats (YAML 1.1 wants a dot)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def parse_value(text: str) -> Any:
    """A YAML scalar / flow value: ``true``, ``1.5``, ``1e-3``, ``[0.1, 0.2]``, ``abc``."""
    return yaml.load(text, Loader=_Loader)


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> EngineConfig:
    """The validated config: model defaults, then the YAML file at ``path`` (if given), then
    the ``overrides`` (``"synth.width=320"``) in order. Raises :class:`ConfigError`."""
    return load_model(EngineConfig, path, overrides)


def load_model(model: type[M], path: str | Path | None = None, overrides: Sequence[str] = (),
               *, section: str | None = None, example: str = "synth.width=320") -> M:
    """Any pydantic config ``model`` loaded as :func:`load_config` loads the engine's: its
    defaults, then the YAML file at ``path``, then ``key=value`` overrides, every defect one
    line naming its source and dotted key. With ``section`` (e.g. ``"policy"``) the file may
    hold the fields under that one top-level key, and an override's key may carry it as a
    prefix (``policy.hidden_dim=64``). ``example`` is the override shown in error hints."""
    data: dict[str, Any] = {}
    if path is not None:
        hint = (f"{model.__name__} fields (e.g. '{example.split('=')[0]}: ...')" if section
                else "sections (e.g. 'synth:')")
        data = _read_yaml(Path(path), hint)
        if section is not None and set(data) == {section} and isinstance(data[section], dict):
            data = data[section]
    problems: list[str] = []
    overridden: list[_Loc] = []
    for item in overrides:
        if section is not None:
            item = item.strip().removeprefix(section + ".")
        loc = _apply_override(data, item, problems, example)
        if loc is not None:
            overridden.append(loc)
    if problems:
        raise ConfigError(problems)
    try:
        return model.model_validate(data)
    except ValidationError as e:
        file_label = str(path) if path is not None else "config"
        lines = []
        for err in e.errors():
            loc = tuple(err["loc"])
            source = OVERRIDE if any(_related(loc, o) for o in overridden) else file_label
            lines.append(f"{source}: {_dotted(loc)}: {_describe(err, loc, model)}")
        raise ConfigError(lines) from None


def dump_config(cfg: BaseModel) -> dict[str, Any]:
    """JSON-able dict of a config (tuples become lists)."""
    return cfg.model_dump(mode="json")


def config_hash(section_model: BaseModel) -> str:
    """sha256 hex digest of the section's canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(dump_config(section_model), sort_keys=True, separators=(",", ":"),
                      ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------------------ helpers
def _read_yaml(path: Path, hint: str = "sections (e.g. 'synth:')") -> dict[str, Any]:
    """Top-level mapping of the YAML file (empty file: ``{}``)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError([f"{path}: config file not found"]) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError([f"{path}: cannot read config file: {e}"]) from None
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        where = ""
        mark = getattr(e, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        what = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError([f"{path}: YAML syntax error{where}: {what}"]) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: top level must be a mapping of {hint}, "
                           f"got {_type_name(data)}"])
    return data


def _apply_override(data: dict[str, Any], item: str, problems: list[str],
                    example: str = "synth.width=320") -> _Loc | None:
    """Set ``key=value`` into ``data``; on a defect append a problem and return None."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep:
        problems.append(f"{OVERRIDE}: {item!r}: expected key=value (e.g. {example})")
        return None
    parts = key.split(".")
    if any(not p.strip() for p in parts):
        problems.append(f"{OVERRIDE}: {item!r}: empty key part in {key!r}")
        return None
    parts = [p.strip() for p in parts]
    try:
        value = parse_value(text)
    except yaml.YAMLError as e:
        what = getattr(e, "problem", None) or str(e).splitlines()[0]
        problems.append(f"{OVERRIDE}: {key}: cannot parse value {text!r}: {what}")
        return None
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            problems.append(f"{OVERRIDE}: {key}: cannot set it, "
                            f"{'.'.join(parts[:i + 1])} is not a mapping")
            return None
        node = child
    node[parts[-1]] = value
    return tuple(parts)


def _related(loc: _Loc, override: _Loc) -> bool:
    """True when one location is a prefix of the other."""
    n = min(len(loc), len(override))
    return tuple(loc[:n]) == tuple(override[:n])


def _dotted(loc: _Loc) -> str:
    """``('synth', 'range_m', 0)`` -> ``synth.range_m[0]``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _show(v: Any) -> str:
    """A value as the user wrote it, shortened."""
    if v is None:
        text = "null"
    elif isinstance(v, bool):
        text = "true" if v else "false"
    else:
        text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


_TYPE_NAMES: dict[type, str] = {dict: "a mapping", list: "a list", str: "a string"}


def _type_name(v: Any) -> str:
    """``a mapping`` / ``a list`` / ... or the value itself."""
    return _TYPE_NAMES.get(type(v), _show(v))


def _model_at(loc: _Loc, root: type[BaseModel] = EngineConfig) -> type[BaseModel] | None:
    """The model class holding the keys at ``loc`` (``()`` is ``root``)."""
    model: type[BaseModel] = root
    for part in loc:
        field = model.model_fields.get(part) if isinstance(part, str) else None
        ann = field.annotation if field is not None else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model = ann
    return model


_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
           "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}
_EXPECTED = {
    "int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
    "float_type": "a number", "float_parsing": "a number", "finite_number": "a finite number",
    "bool_type": "true or false", "bool_parsing": "true or false",
    "model_type": "a mapping", "model_attributes_type": "a mapping", "dict_type": "a mapping",
    "tuple_type": "a list", "list_type": "a list", "string_type": "a string",
}


def _describe(err: Any, loc: _Loc, root: type[BaseModel] = EngineConfig) -> str:
    """One pydantic error as a short sentence (without source and key)."""
    kind, ctx, got = err["type"], err.get("ctx") or {}, err.get("input")
    if kind == "extra_forbidden":
        model = _model_at(loc[:-1], root)
        known = ", ".join(model.model_fields) if model is not None else "?"
        return f"unknown key (known: {known})"
    if kind in _EXPECTED:
        return f"expected {_EXPECTED[kind]}, got {_show(got)}"
    if kind in _BOUNDS:
        op, name = _BOUNDS[kind]
        bound = ctx.get(name)
        if isinstance(bound, float) and bound.is_integer():
            bound = int(bound)
        return f"must be {op} {bound}, got {_show(got)}"
    if kind == "value_error" and "error" in ctx:
        return str(ctx["error"])
    if kind == "missing":
        return "required key is missing"
    return f"{err['msg']}, got {_show(got)}"
