"""Recorded playback of logged runs in Meshcat: several runs side by side, the plan as a
translucent ghost on each, the perturbation windows marked, a legend on the page.

A playback diagram has no dynamics: `TrajectorySource` systems replay the logged states
(first-order hold between the knots) into the experiment's own drawing (the UR10's
`MeshcatVisualizer`, the joint's `VariableStiffnessJointVisualizer`), and
`PulseMarkers` shows a marker while a pulse acts. `record_playback` runs it under
Meshcat's recording (`StartRecording` / `PublishRecording`), so the page's animation
controls scrub through the run; `StaticHtml` of the same Meshcat is a self-contained
page. Each experiment builds its playback in `Experiment.make_playback`.
"""

from __future__ import annotations

import dataclasses
import html

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, EventStatus, LeafSystem
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

PLAN_COLOR = (1.0, 0.55, 0.0)
"""The ghost's tint (orange); drawn with `GHOST_ALPHA`."""
GHOST_ALPHA = 0.3
MARKER_COLOR = (0.9, 0.05, 0.05)
"""Perturbation markers (red)."""
RUN_COLORS = ((0.1, 0.45, 0.75), (0.15, 0.6, 0.25), (0.35, 0.35, 0.35), (0.55, 0.25, 0.65),
              (0.8, 0.7, 0.1), (0.2, 0.7, 0.7))
"""The tints of the runs, in the order they are laid out (the first keeps the model's
own colours where it has them)."""
FRAMES_PER_SECOND = 32.0


@dataclasses.dataclass
class Playback:
    """A playback diagram with what the page around it shows.

    Attributes:
        diagram: The diagram to simulate for `duration` seconds.
        duration: The runs' length [s].
        legend: (label, rgb, alpha) per entry.
        camera: (position, target) of the camera, framed on the models.
        keep: Objects the diagram uses without owning (a kinematics-only plant).
    """

    diagram: Diagram
    duration: float
    legend: list[tuple[str, tuple, float]]
    camera: tuple[list[float], list[float]]
    keep: list = dataclasses.field(default_factory=list)


def trajectory_source(t: np.ndarray, values: np.ndarray) -> TrajectorySource:
    """Replays `values` (K, n) sampled at `t` (K,), first-order hold between samples."""
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float)
    keep = np.concatenate([[True], np.diff(t) > 0])  # a repeated time would make the hold singular
    return TrajectorySource(PiecewisePolynomial.FirstOrderHold(t[keep], values[keep].T))


def tinted(rgb, tint, weight: float = 0.65) -> tuple[float, float, float]:
    """`rgb` pulled towards `tint` by `weight`."""
    return tuple(float((1 - weight) * a + weight * b) for a, b in zip(rgb, tint, strict=True))


def run_tint(index: int):
    """The tint of the `index`-th run laid out: None (the model's own colours) for the first."""
    return None if index == 0 else RUN_COLORS[index % len(RUN_COLORS)]


LEGEND_TAIL = [("the plan (ghost)", PLAN_COLOR, GHOST_ALPHA), ("a pulse pushing the link", MARKER_COLOR, 1.0)]
"""The legend entries every playback ends with."""


class PulseMarkers(LeafSystem):
    """Shows Meshcat paths while their pulses act, hides them otherwise.

    Args:
        meshcat: Where the markers are.
        windows: (path, start, stop) per marker: `path` is visible on [start, stop).
        publish_period: How often visibility is written [s] (every change is also
            written at its exact time).

    .. pydrake_system::

        name: PulseMarkers
    """

    def __init__(self, meshcat: Meshcat, *, windows, publish_period: float = 1 / FRAMES_PER_SECOND):
        super().__init__()
        self._meshcat = meshcat
        self._windows = [(str(path), float(start), float(stop)) for path, start, stop in windows]
        self._shown: dict[str, bool] = {}
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context):
        t = context.get_time()
        visible: dict[str, bool] = {}
        for path, start, stop in self._windows:
            visible[path] = visible.get(path, False) or start <= t < stop
        for path, shown in visible.items():
            if self._shown.get(path) != shown:
                self._meshcat.SetProperty(path, "visible", shown, t)
                self._shown[path] = shown
        return EventStatus.Succeeded()


def record_playback(meshcat: Meshcat, playback: Playback) -> None:
    """Plays `playback` into `meshcat`'s recording and publishes it (camera set first)."""
    meshcat.SetCameraPose(*playback.camera)
    meshcat.SetProperty("/Axes", "visible", False)  # the world triad would sit inside a model
    meshcat.StartRecording(frames_per_second=FRAMES_PER_SECOND, set_visualizations_while_recording=False)
    simulator = Simulator(playback.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(playback.duration)
    meshcat.StopRecording()
    meshcat.PublishRecording()


def legend_html(legend) -> str:
    """A small fixed box listing each entry's colour and label."""
    rows = "".join(
        f'<div><span style="display:inline-block;width:12px;height:12px;margin-right:6px;'
        f'background:rgba({int(255 * r)},{int(255 * g)},{int(255 * b)},{max(alpha, 0.45):.2f});'
        f'border:1px solid #555"></span>{html.escape(label)}</div>'
        for label, (r, g, b), alpha in legend)
    return ('<div id="cofc-legend" style="position:fixed;top:10px;left:10px;z-index:10;'
            'background:rgba(255,255,255,0.88);font:13px sans-serif;padding:6px 10px;'
            f'border-radius:4px;pointer-events:none">{rows}</div>')


def page_with_legend(page: str, legend) -> str:
    """`page` (Meshcat's StaticHtml) with `legend_html` before its closing body tag."""
    box = legend_html(legend)
    index = page.rfind("</body>")
    return page + box if index < 0 else page[:index] + box + page[index:]
