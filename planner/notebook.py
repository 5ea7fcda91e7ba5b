"""What the notebooks share: a folder for their pictures and logs, a figure shown as a PNG,
a Markdown table. matplotlib and IPython are imported on first use."""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path


def output_dir() -> Path:
    """``$CRADLE_NOTEBOOK_OUT``, or a new temporary folder: pictures and logs never go
    into the repository."""
    out = Path(os.environ.get("CRADLE_NOTEBOOK_OUT") or tempfile.mkdtemp(prefix="cradle-notebook-"))
    out.mkdir(parents=True, exist_ok=True)
    return out


def show(fig) -> None:
    """Display a matplotlib figure as a PNG and close it."""
    from IPython.display import Image, display

    from .plots import pyplot

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    pyplot().close(fig)
    display(Image(data=buf.getvalue(), format="png"))


def md_table(header, rows) -> None:
    """Display a Markdown table from a header and rows of cells."""
    from IPython.display import Markdown, display

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    display(Markdown("\n".join(lines)))
