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
    return parse_toml(path, error), path


def parse_toml(path: Path, error) -> dict:
    """A TOML file's tables; ``error(path, None, reason)`` for text that is not UTF-8, not TOML, or
    nested deeper than a data file can be."""
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(path, None, f"not UTF-8 text (TOML files are UTF-8): byte 0x{exc.object[exc.start]:02x} at "
                                f"position {exc.start}") from None
    except OSError as exc:
        raise error(path, None, f"cannot be read ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(path, None, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise error(path, None, "not valid TOML here: its arrays or tables are nested too deeply") from None
