"""One colour per response, everywhere: the reports' figures, the sweep's and Table I's
plots and the Meshcat replays (each run's model is tinted in it, and its legend swatch
is that colour). The plan's ghost (orange) and the pulses (red) have colours of their
own that no response uses.
"""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.patches import Patch

PLAN_COLOR = (1.0, 0.55, 0.0)
"""The plan: the replays' translucent ghost (orange)."""
PULSE_COLOR = (0.9, 0.05, 0.05)
"""A pulse acting: the replays' markers and the figures' shaded windows (red)."""
CONTROLLER_COLORS: dict[str, tuple[float, float, float]] = {
    "ci": (0.12, 0.47, 0.71),  # blue
    "cii": (0.58, 0.40, 0.74),  # purple
    "feedforward": (0.45, 0.45, 0.45),  # grey
    "saturated_lqr": (0.17, 0.63, 0.17),  # green
    "riccati_cqp": (0.55, 0.34, 0.29),  # brown
    "rti": (0.89, 0.47, 0.76),  # pink
    "analytic_law": (0.74, 0.74, 0.13),  # olive
    "offline_gated_feedback": (0.09, 0.75, 0.81),  # cyan
    "baseline_unperturbed": (0.0, 0.0, 0.0),  # black
}
"""The registry's controllers (and the joint's unperturbed baseline) by name."""
OTHER_COLORS = ((0.30, 0.30, 0.65), (0.65, 0.45, 0.10), (0.20, 0.55, 0.55), (0.50, 0.15, 0.35))
"""For responses of other names, in the order they come."""
COLOR_NAMES = {(0.12, 0.47, 0.71): "blue", (0.58, 0.40, 0.74): "purple", (0.45, 0.45, 0.45): "grey",
               (0.17, 0.63, 0.17): "green", (0.55, 0.34, 0.29): "brown", (0.89, 0.47, 0.76): "pink",
               (0.74, 0.74, 0.13): "olive", (0.09, 0.75, 0.81): "cyan", (0.0, 0.0, 0.0): "black",
               PLAN_COLOR: "orange", PULSE_COLOR: "red", (0.30, 0.30, 0.65): "indigo",
               (0.65, 0.45, 0.10): "ochre", (0.20, 0.55, 0.55): "teal", (0.50, 0.15, 0.35): "wine"}
"""A word for each colour above (the live Meshcat's legend, printed in the terminal)."""


def controller_color(name: str, index: int = 0) -> tuple[float, float, float]:
    """The colour of response `name`; a name outside `CONTROLLER_COLORS` takes the
    `index`-th of `OTHER_COLORS` (its position among the responses drawn)."""
    return CONTROLLER_COLORS.get(name, OTHER_COLORS[index % len(OTHER_COLORS)])


def color_name(rgb: Sequence[float]) -> str:
    """The word for a colour of this module ("blue"), or its rgb figures."""
    key = tuple(float(c) for c in rgb)
    return COLOR_NAMES.get(key, "rgb(" + ", ".join(f"{c:.2f}" for c in key) + ")")


def figure_legend(fig, axes, pulse: Patch | None, **options):
    """One legend for the whole figure, outside its panels (so it covers no data): the
    labelled artists of `axes`, in order, then the pulse windows' handle when there is one;
    `options` go to ``Figure.legend`` (``loc="outside right center"`` by default)."""
    handles, labels = [], []
    for ax in axes:
        more, texts = ax.get_legend_handles_labels()
        handles, labels = [*handles, *more], [*labels, *texts]
    if pulse is not None:
        handles, labels = [*handles, pulse], [*labels, pulse.get_label()]
    return fig.legend(handles, labels, **{"loc": "outside right center", "fontsize": 8, **options})


def shade_pulses(axes, pulses, *, end: float, start: float = 0.0) -> Patch | None:
    """Shades each pulse's window [start, stop) on every axis of `axes`, cut to the run's
    span [start, end] (a pulse outside it is not drawn); returns the legend handle, or
    None when no pulse falls inside."""
    shown = False
    for pulse in pulses:
        lo, hi = max(float(pulse.start), start), min(float(pulse.stop), end)
        if hi <= lo:
            continue
        shown = True
        for ax in axes:
            ax.axvspan(lo, hi, color=PULSE_COLOR, alpha=0.12, lw=0)
    return Patch(color=PULSE_COLOR, alpha=0.12, lw=0, label="pulse acting") if shown else None
