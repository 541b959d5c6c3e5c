"""A Meshcat view of the variable-stiffness joint: the link turns by q, a slider shows z."""

from __future__ import annotations

import logging

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import EventStatus, LeafSystem

from cofc_drake.visualization.playback import tinted

LINK_LENGTH = 1.0  # [m], drawing only
SPRING_LENGTH = 0.8  # [m], drawing only: the spring's full length at z = 0
CLAMP_COLOR = (0.05, 0.05, 0.05)


def start_meshcat(port: int | None = None, *, announce: bool = True) -> Meshcat:
    """A Meshcat server listening on 127.0.0.1 only (Drake's default listens on all interfaces).

    Args:
        port: The port (None: Drake's first free one from 7000).
        announce: False keeps Drake's "Meshcat listening for connections at ..." out of
            the log: for a Meshcat that only records a replay file, or whose caller
            prints its address itself.
    """
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    if not announce:
        drake_log.setLevel(max(level, logging.WARNING))
    try:
        return Meshcat(MeshcatParams(host="127.0.0.1", port=port))
    finally:
        drake_log.setLevel(level)


class VariableStiffnessJointVisualizer(LeafSystem):
    """Draws the joint of Fig. 1 in Meshcat at `publish_period`.

    The link rotates about the vertical axis by q; the leaf spring lies along
    the link, and the clamp (black) slides towards the tip as z grows, so the
    spring's active length (blue) is (1 - 0.8 z) of its full length. Each
    publish is also written to the Meshcat recording at the simulation time,
    so `Meshcat.StartRecording` / `PublishRecording` replay the run.

    Args:
        meshcat: Where to draw.
        publish_period: How often the pose is written [s].
        prefix: The drawing's Meshcat path.
        origin: Where the joint's base stands [m] (several joints side by side).
        tint: A colour (rgb) the drawing is pulled towards (None: the model's own).
        alpha: Opacity (a translucent ghost of the plan: 0.3).

    .. pydrake_system::

        name: VariableStiffnessJointVisualizer
        input_ports:
        - state
    """

    def __init__(self, *, meshcat: Meshcat, publish_period: float = 1 / 32, prefix: str = "vsa",
                 origin=(0.0, 0.0, 0.0), tint=None, alpha: float = 1.0):
        super().__init__()
        self._meshcat = meshcat
        self._prefix = f"/{prefix}"
        self._state = self.DeclareVectorInputPort("state", 4)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        p = self._prefix

        def color(rgb):
            return Rgba(*(rgb if tint is None else tinted(rgb, tint)), alpha)

        meshcat.SetTransform(p, RigidTransform(np.asarray(origin, dtype=float)))
        meshcat.SetObject(f"{p}/base", Cylinder(0.12, 0.3), color((0.3, 0.3, 0.3)))
        meshcat.SetTransform(f"{p}/base", RigidTransform([0, 0, -0.15]))
        meshcat.SetObject(f"{p}/link/bar", Box(LINK_LENGTH, 0.08, 0.08), color((0.75, 0.75, 0.78)))
        meshcat.SetTransform(f"{p}/link/bar", RigidTransform([LINK_LENGTH / 2, 0, 0.1]))
        meshcat.SetObject(f"{p}/link/tip", Sphere(0.07), color((0.2, 0.2, 0.2)))
        meshcat.SetTransform(f"{p}/link/tip", RigidTransform([LINK_LENGTH, 0, 0.1]))
        meshcat.SetObject(f"{p}/link/spring", Box(1.0, 0.02, 0.05), color((0.1, 0.35, 0.9)))
        # the clamp in black, untinted: a colour no legend entry (run, ghost, pulse) uses
        meshcat.SetObject(f"{p}/link/clamp", Box(0.06, 0.12, 0.12), Rgba(*CLAMP_COLOR, alpha))

    @property
    def prefix(self) -> str:
        """The Meshcat path of this joint's drawing (its link is ``prefix + "/link"``)."""
        return self._prefix

    def get_state_input_port(self):
        return self._state

    def _publish(self, context):
        q, _, z, _ = self._state.Eval(context)
        t = context.get_time()
        p = self._prefix
        active = SPRING_LENGTH * (1.0 - 0.8 * float(np.clip(z, 0.0, 1.0)))
        clamp_x = SPRING_LENGTH - active
        self._meshcat.SetTransform(f"{p}/link", RigidTransform(RotationMatrix.MakeZRotation(q)), t)
        self._meshcat.SetTransform(f"{p}/link/spring", RigidTransform([clamp_x + active / 2, 0, 0]), t)
        self._meshcat.SetProperty(f"{p}/link/spring", "scale", [active, 1.0, 1.0], t)
        self._meshcat.SetTransform(f"{p}/link/clamp", RigidTransform([clamp_x, 0, 0.0]), t)
        return EventStatus.Succeeded()
