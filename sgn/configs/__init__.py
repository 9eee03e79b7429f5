"""The configs that ship inside the package (``sgn/configs/*.yaml``, package data).

Read with ``importlib.resources``, so they are there in an installed wheel as in a
checkout (where the top-level ``configs/`` links to this folder). Every ``--config``
and :func:`sgn.models.build_model` take a path or one of these names (``sgn_tiny``,
with or without ``.yaml``); a path that exists wins over a name. Stdlib only.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path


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
        raise ValueError(f"no packaged config {name!r}; choose from {', '.join(packaged_configs())} "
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
    hint = f" (nor a packaged config: {', '.join(packaged_configs())})" if bare else ""
    raise FileNotFoundError(f"config not found: {path}{hint}")


def describe(name: str) -> str:
    """The first comment line of a packaged config (what it is), or ''."""
    for line in packaged_config_text(name).splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
        if line.strip():
            break
    return ""
