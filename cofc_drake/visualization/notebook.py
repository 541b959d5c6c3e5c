"""What a tutorial or an example needs to run both as a script and as a notebook.

A script reads its options from the command line and saves its figures to files. A
notebook (Jupyter, VS Code, or jupytext's percent format opened as one) has no command
line of its own (its kernel's ``argv`` is ``-f <connection>.json``) and shows its figures
inline. `script_arguments`, `show_figure` and `show_image` do the right thing in each.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import matplotlib.pyplot as plt


def in_notebook() -> bool:
    """True when the code runs in a Jupyter kernel (IPython's ZMQ shell), False in a script
    or a terminal IPython."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def script_arguments(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    """The options of `parser`: from the command line (or `argv`) in a script, its defaults
    in a notebook, whose kernel's own arguments are not the tutorial's."""
    return parser.parse_args([] if in_notebook() else argv)


def show_figure(fig, path: str | pathlib.Path | None = None, *, dpi: int = 110) -> pathlib.Path | None:
    """Saves `fig` to `path` (folders created) and shows it: inline in a notebook (the
    figure stays open for the notebook's backend to draw after the cell), closed in a script.

    Returns:
        The path written, or None without one.
    """
    written = None
    if path is not None:
        written = pathlib.Path(path)
        written.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(written, dpi=dpi)
    if not in_notebook():
        plt.close(fig)
    return written


def show_image(path: str | pathlib.Path, *, width: float = 10.0) -> None:
    """Shows a saved image (a job's figure) inline in a notebook; nothing in a script, where
    the file is the result."""
    if not in_notebook():
        return
    image = plt.imread(pathlib.Path(path))
    fig, ax = plt.subplots(figsize=(width, width * image.shape[0] / image.shape[1]))
    ax.imshow(image)
    ax.set_axis_off()
    fig.tight_layout(pad=0)
