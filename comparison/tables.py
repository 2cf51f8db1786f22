"""Readable text tables of named matrices and metric rows."""
from __future__ import annotations

import numpy as np
import pandas as pd


def matrix_frame(M: np.ndarray, rows, cols) -> pd.DataFrame:
    """A DataFrame of matrix M with named rows and columns (vectors become one column)."""
    M = np.asarray(M, dtype=float)
    if M.ndim == 1:
        M = M[:, None]
    return pd.DataFrame(M, index=list(rows), columns=list(cols))


def format_frame(df: pd.DataFrame, title: str | None = None, digits: int = 5) -> str:
    """Fixed-width text of a frame with compact general-format numbers."""
    def fmt(v):
        if isinstance(v, (float, np.floating)):
            if v == 0:
                return "0"
            return f"{v:.{digits}g}"
        return str(v)
    text = df.to_string(formatters={c: fmt for c in df.columns})
    return f"{title}\n{text}" if title else text


def file_label(name: str) -> str:
    """A controller or plant name as a file-name part (``module:attr`` -> ``module-attr``)."""
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in name)


def _check_target(path) -> None:
    """Refuse a file path that is a folder (the rename onto it would fail after the work)."""
    if path.is_dir():
        raise IsADirectoryError(21, "is a folder, not a file", str(path))


def check_outputs(folder, names, option: str = "--out-dir") -> None:
    """Before any work: each file a command will write into ``folder`` can be written (none of the
    names is a folder, none a read-only file)."""
    import os
    from pathlib import Path
    for name in names:
        p = Path(folder) / name
        if p.is_dir():
            raise ValueError(f"{option} {folder}: {name} is a folder where the command writes a file; "
                             "move it away or choose another --out-dir")
        if p.exists() and not os.access(p, os.W_OK):
            raise ValueError(f"{option} {folder}: {name} is not writable")


def write_csv(df, path, **kwargs):
    """``df.to_csv`` to a temporary name, then renamed: a failure leaves no half-written file."""
    import os
    from pathlib import Path
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        _check_target(path)
        df.to_csv(tmp, **kwargs)
        os.replace(tmp, path)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_text(path, text: str):
    """A text file written to a temporary name, then renamed."""
    import os
    from pathlib import Path
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        _check_target(path)
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path
