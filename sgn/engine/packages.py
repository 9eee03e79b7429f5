"""Model packages (``.pt2`` from ``sgn export``) as files: whole or not, their SHA-256, pinning
one, and what loading one means.

A package is an AOTInductor archive, a zip holding a compiled shared library, and loading it
(``sgn predict --model``, ``sgn eval --model``, ``torch._inductor.aoti_load_package``) runs that
native code in the loading process. A checkpoint is read without running anything from it
(docs/errors.md); a package cannot be: load the packages you made or trust, and pin one by its
SHA-256, which ``sgn export`` prints and writes beside it (``<name>.pt2.sha256``, the format of
``sha256sum``), with ``--model-sha256``: any other file is refused before it is loaded.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import zipfile
from pathlib import Path

from sgn.errors import InputError

NATIVE_CODE = ("a model package is compiled native code that runs in this process when it loads (it cannot be "
               "checked the way a checkpoint is): load only packages you made or trust, and pin one with "
               "--model-sha256 (sgn export prints its SHA-256)")
_HEX = re.compile(r"[0-9a-f]{64}")
_CHUNK = 1 << 20


def sha256_file(path: str | os.PathLike) -> str:
    """The SHA-256 of a file, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()


def sha256_path(package: str | os.PathLike) -> Path:
    """Where ``sgn export`` records a package's SHA-256: ``<package>.sha256``."""
    package = Path(package)
    return package.with_name(package.name + ".sha256")


def write_sha256(package: str | os.PathLike) -> tuple[str, Path]:
    """Record a package's SHA-256 beside it (``sha256sum -c`` reads the file); returns both."""
    from sgn.data.io import write_text_atomic

    digest = sha256_file(package)
    path = sha256_path(package)
    write_text_atomic(path, f"{digest}  {Path(package).name}\n")
    return digest, path


def parse_sha256(value: str) -> str:
    """``--model-sha256``: 64 hex digits, or a ``.sha256`` file (``sgn export``'s, or any
    ``sha256sum`` line) holding them."""
    text = value.strip()
    if not _HEX.fullmatch(text.lower()) and Path(text).is_file():
        first = Path(text).read_text(errors="replace").split()
        text = first[0] if first else ""
    if not _HEX.fullmatch(text.lower()):
        raise InputError(f"--model-sha256 takes the 64 hex digits `sgn export` printed (or its .sha256 file), "
                         f"got {value!r}")
    return text.lower()


def is_package(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a readable zip holding an AOTInductor model (``*/data/aotinductor/*``)."""
    try:
        with zipfile.ZipFile(path) as z:
            return any("/data/aotinductor/" in n for n in z.namelist())
    except (OSError, zipfile.BadZipFile, EOFError):
        return False


def check_package_file(path: str | os.PathLike) -> None:
    """Refuse, in one line naming the file, a package that is missing, not a whole zip archive
    (truncated by a copy, damaged) or a zip of something else (a checkpoint), before torch reads
    it (whose loader reports a truncated file as an outdated package of another torch)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model package not found: {path}")
    redo = "copy it again, or make it again with `sgn export`"
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            damaged = z.testzip()  # reads every member: a CRC that does not match names it
    except (zipfile.BadZipFile, EOFError) as exc:
        size = path.stat().st_size
        raise InputError(f"{path} is not a whole model package (truncated or damaged, {size} bytes: {exc}): "
                         f"{redo}") from None
    if damaged is not None:
        raise InputError(f"{path} is damaged (its member {damaged} does not match its checksum): {redo}")
    if not any("/data/aotinductor/" in n for n in names):
        hint = " (a checkpoint? give it with --checkpoint)" if any(n.endswith("/data.pkl") for n in names) else ""
        raise InputError(f"{path} is a zip archive but not a model package from `sgn export`{hint}")


def pinned_copy(path: str | os.PathLike, sha256: str, folder: str | os.PathLike) -> Path:
    """A copy of ``path`` in ``folder`` (private to the caller) whose SHA-256 is ``sha256``,
    hashed while copying, so that what is loaded is what was checked; any other file is
    refused naming both digests."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model package not found: {path}")
    copy = Path(folder) / path.name
    digest = hashlib.sha256()
    with open(path, "rb") as src, open(copy, "wb") as dst:
        for block in iter(lambda: src.read(_CHUNK), b""):
            digest.update(block)
            dst.write(block)
    if digest.hexdigest() != sha256:
        copy.unlink()
        raise InputError(f"{path}: its SHA-256 is {digest.hexdigest()}, not the pinned {sha256} "
                         "(--model-sha256): refused, not loaded")
    shutil.copystat(path, copy)
    return copy
