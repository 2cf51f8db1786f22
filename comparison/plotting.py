"""Shared matplotlib set-up for the PNG figures (headless)."""
from __future__ import annotations

from pathlib import Path


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig, path: Path, dpi: int = 120) -> Path:
    """Lay out, write and close a figure; returns its path."""
    import os
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")      # written whole, then renamed
    try:
        if path.is_dir():
            raise IsADirectoryError(21, "is a folder, not a file", str(path))
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
        pyplot().close(fig)
    return path
