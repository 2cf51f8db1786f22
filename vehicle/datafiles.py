"""Finding and reading the TOML data files (shipped by name, or a user's by path)."""
from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path


def shipped(folder: str) -> list[str]:
    """Names of the TOML files in ``data/<folder>``."""
    root = resources.files("latstab_data") / folder
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_toml(name_or_path, folder: str, what: str, error) -> tuple[dict, Path]:
    """Parse a shipped ``data/<folder>/<name>.toml`` or a file path.

    ``error(path, key, reason)`` builds the exception raised for a missing
    file, an unknown name (listing the shipped ones) or invalid TOML.
    """
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).is_file():
        path = Path(text)
    else:
        path = Path(str(resources.files("latstab_data") / folder / f"{text}.toml"))
        if not path.exists():
            raise error(path, None, f"no shipped {what} {text!r}; known: {shipped(folder)}")
    if not path.is_file():
        raise error(path, None, "file not found")
    try:
        return tomllib.loads(path.read_text()), path
    except tomllib.TOMLDecodeError as exc:
        raise error(path, None, f"not valid TOML: {exc}") from None
