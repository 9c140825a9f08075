"""Names of a timing log's rotated files, and the rotation's renames (logrotate-style).

``timing.bstl`` is the file being written; ``timing.bstl.1`` the newest rotated one,
``timing.bstl.2`` the one before, and so on.  Each may have a ``<file>.summary.json`` beside
it, which moves with it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any


def rotated(path: str | Path, n: int) -> Path:
    """Return the name of the ``n``-th rotated file of ``path`` (1: the newest)."""
    return Path(f"{path}.{n}")


def summary_path(path: str | Path) -> Path:
    """Return the summary file beside the log ``path``."""
    return Path(f"{path}.summary.json")


def rotated_files(path: str | Path) -> list[Path]:
    """Return the rotated files of ``path`` that exist, oldest first (``.N`` ... ``.1``)."""
    p = Path(path)
    pattern = re.compile(re.escape(p.name) + r"\.([1-9][0-9]*)")
    found = []
    if p.parent.is_dir():
        for q in p.parent.iterdir():
            m = pattern.fullmatch(q.name)
            if m is not None:
                found.append((int(m.group(1)), q))
    return [q for _, q in sorted(found, reverse=True)]


def shift(path: Path, keep: int, summary: dict[str, Any]) -> None:
    """Turn the closed file ``path`` into ``path.1`` with ``summary``, shifting the older ones.

    ``.keep`` (the oldest kept) is deleted, ``.N`` becomes ``.N+1``; with ``keep`` 0 the file
    itself is deleted.
    """
    if keep == 0:
        path.unlink()
        return
    for n in range(keep, 0, -1):
        src, dst = rotated(path, n), rotated(path, n + 1)
        if n == keep:
            src.unlink(missing_ok=True)
            summary_path(src).unlink(missing_ok=True)
        elif src.exists():
            src.replace(dst)
            if summary_path(src).exists():
                summary_path(src).replace(summary_path(dst))
    path.replace(rotated(path, 1))
    summary_path(rotated(path, 1)).write_text(json.dumps(summary, indent=2) + "\n")
