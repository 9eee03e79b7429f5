"""Configs: the ones that ship inside the package (``sgn/configs/*.yaml``, package data),
and :func:`load_config`, the one reader of a config for every command and for
:func:`sgn.models.build_model`.

The packaged files are read with ``importlib.resources``, so they are there in an installed
wheel as in a checkout (where the top-level ``configs/`` links to this folder). Every
``--config`` takes a path or one of these names (``sgn_tiny``, with or without ``.yaml``);
a path that exists wins over a name. Loading one needs PyYAML and the config table
(``sgn.configs.schema``), which checks its keys and values.
"""

from __future__ import annotations

import copy
import os
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

from sgn.errors import InputError, SGNUserError


def _folder():
    return resources.files(__name__)


def _stem(name: str) -> str:
    return name[:-5] if name.endswith(".yaml") else name


def packaged_configs() -> list[str]:
    """Names of the packaged configs, sorted."""
    return sorted(p.name[:-5] for p in _folder().iterdir() if p.name.endswith(".yaml"))


def packaged_config_text(name: str) -> str:
    """The YAML text of a packaged config; ``ValueError`` naming the choices when unknown."""
    if _stem(name) not in packaged_configs():
        raise InputError(f"no packaged config {name!r}; choose from {', '.join(packaged_configs())} "
                         "(or give the path of a YAML file)")
    return _folder().joinpath(f"{_stem(name)}.yaml").read_text(encoding="utf-8")


def packaged_config_path(name: str) -> Path:
    """The file of a packaged config (``ValueError`` when unknown)."""
    packaged_config_text(name)
    with resources.as_file(_folder().joinpath(f"{_stem(name)}.yaml")) as p:
        return Path(p)


def resolve_config(name_or_path: str | os.PathLike) -> Path:
    """The config file for ``name_or_path``: the path itself when it is a file, else the
    packaged config of that name; ``FileNotFoundError`` when it is neither."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    text = os.fspath(name_or_path)
    bare = "/" not in text and os.sep not in text
    if bare and _stem(text) in packaged_configs():
        return packaged_config_path(text)
    hint = ""
    if bare:
        import difflib

        close = difflib.get_close_matches(_stem(text), packaged_configs(), n=1, cutoff=0.6)
        guess = f"; did you mean {close[0]!r}?" if close else ""
        hint = f" (nor a packaged config: {', '.join(packaged_configs())}{guess})"
    raise FileNotFoundError(f"config not found: {path}{hint}")


def describe(name: str) -> str:
    """What a packaged config is: the first paragraph of its leading comment, joined into one
    line (up to its first full stop, so a long paragraph is not cut mid-sentence), or ''."""
    lines = []
    for line in packaged_config_text(name).splitlines():
        if not line.startswith("#") or not line.lstrip("# ").strip():
            break
        lines.append(line.lstrip("# ").strip())
    text = " ".join(lines)
    end = text.find(". ")
    return text[:end + 1] if end >= 0 else text


# ----------------------------------------------------------------------------- loading

def load_config(source: Mapping[str, Any] | str | os.PathLike, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """The config dict of ``source``: a YAML file's path, a packaged config's name, or a
    mapping (copied); ``overrides`` are ``KEY=VALUE`` strings (dotted keys, YAML values)
    applied in order. A file's config gets its stem as ``name`` when it sets none. Errors
    (not UTF-8, bad YAML, not a mapping, unknown keys and bad values of the config table, a bad
    override) are ``SGNUserError`` naming the file."""
    import yaml

    if isinstance(source, Mapping):
        cfg: Any = copy.deepcopy(dict(source))
        path = None
    else:
        path = resolve_config(source)
        try:
            with open(path, encoding="utf-8") as f:
                cfg = yaml.safe_load(f)
        except UnicodeDecodeError:
            raise SGNUserError(f"config {path} is not a text file (not UTF-8)") from None
        except yaml.YAMLError as exc:
            raise SGNUserError(f"config {path} is not valid YAML{yaml_error_position(exc)}") from exc
        if not isinstance(cfg, dict):
            raise SGNUserError(f"config {path} must be a mapping at the top level")
    source = "config" if path is None else f"config {path}"
    check_sections(cfg, source)
    if path is not None:  # a file's keys and values: errors name the file, not its name: field
        from sgn.configs.schema import validate_config

        validate_config(cfg, source)
    for item in overrides:
        set_key(cfg, *parse_override(item))
    if overrides:
        check_sections(cfg, f"{source} after --set")
        if path is not None:
            validate_config(cfg, f"{source} after --set")
    if path is not None:
        cfg.setdefault("name", path.stem)
    return cfg


SECTIONS = ("data", "model", "train")


def check_sections(cfg: Mapping[str, Any], source: str) -> None:
    """Each of the ``data`` / ``model`` / ``train`` sections a config holds is a mapping of keys
    (``data: [1, 2]`` would otherwise fail far from the file, in whichever command reads it)."""
    for section in SECTIONS:
        if section in cfg and cfg[section] is not None and not isinstance(cfg[section], Mapping):
            raise SGNUserError(f"{source}: section '{section}' must be a mapping of keys "
                               f"(key: value lines indented under '{section}:'), got {cfg[section]!r}")


def yaml_error_position(exc: Exception) -> str:
    """`` at line L, column C: <problem> (<context>)`` of a PyYAML error (1-based, as editors count)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
    context = getattr(exc, "context", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{where}: {problem}" + (f" ({context})" if context else "")


def parse_override(item: str) -> tuple[str, Any]:
    """``"train.epochs=2"`` -> ``("train.epochs", 2)`` (the value parsed as YAML)."""
    import yaml

    if "=" not in item:
        raise SGNUserError(f"override {item!r} is not KEY=VALUE (e.g. train.epochs=2)")
    key, value = (part.strip() for part in item.split("=", 1))
    if not key or any(not p.strip() for p in key.split(".")):
        raise SGNUserError(f"override key {key!r} is not a dotted config key (e.g. train.epochs)")
    try:
        return key, yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise SGNUserError(f"override {item!r}: value is not valid YAML") from exc


def set_key(cfg: dict[str, Any], dotted: str, value: Any) -> None:
    """``cfg[a][b][c] = value`` for ``dotted`` = ``"a.b.c"``, making missing sections."""
    node = cfg
    parts = dotted.split(".")
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if nxt is None:
            nxt = {}
            node[p] = nxt
        elif not isinstance(nxt, dict):
            raise SGNUserError(f"cannot set {dotted}: {'.'.join(parts[:i + 1])} is {nxt!r}, not a section")
        node = nxt
    node[parts[-1]] = value


def get_key(cfg: Mapping[str, Any], dotted: str) -> Any:
    """``cfg[a][b][c]`` for ``"a.b.c"``; ``KeyError(dotted)`` when a part is missing."""
    node: Any = cfg
    for p in dotted.split("."):
        if not isinstance(node, Mapping) or p not in node:
            raise KeyError(dotted)
        node = node[p]
    return node
