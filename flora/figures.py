"""Headless matplotlib for the reports and benchmarks: the one place figures are set up and written.

Imported lazily by the plotting functions so the CLI and the nodes never pay for matplotlib.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["pyplot", "save_figure"]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, title: str, dpi: int = 110, title_size: float | None = None) -> Path:
    """Title ``fig``, lay it out, write it to ``path`` (making its folder) and close it; returns the path."""
    path = Path(path)
    fig.suptitle(title, **({} if title_size is None else {"fontsize": title_size}))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return path
