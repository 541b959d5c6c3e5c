"""The replays in a real browser: the runs and the plan's ghost are on the page.

Marked ``browser`` (see conftest.py): skipped without Chromium, mandatory in CI.
"""

import matplotlib.image
import numpy as np
import pytest
from conftest import vsa_experiment_for

from cofc_drake.diagrams.ur10_experiment import Ur10Case, Ur10Scenario
from cofc_drake.experiment import Experiment
from cofc_drake.jobs.report import write_replay
from cofc_drake.visualization.screenshot import render_html_to_png
from cofc_drake.visualization.vsa_meshcat import start_meshcat

pytestmark = pytest.mark.browser


def colour_counts(png) -> dict[str, int]:
    """Pixels only the models can give on Meshcat's grey background: blue (the UR10's
    joints), green (the second run's tint) and orange (the plan's ghost); the legend's
    corner (whose swatches have these colours) is left out."""
    rgb = matplotlib.image.imread(png)[..., :3].copy()
    rgb[:160, :300] = 0.5
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return {"blue": int(np.sum((b > r + 0.25) & (b > 0.45) & (g < b))),
            "green": int(np.sum((g > r + 0.12) & (g > b + 0.08))),
            "orange": int(np.sum((r > b + 0.12) & (r > g + 0.05) & (g > b + 0.08)))}


def screenshots(tmp_path, experiment, logs=None):
    empty = start_meshcat()
    empty.SetProperty("/Axes", "visible", False)  # the world triad is blue too
    (tmp_path / "empty.html").write_text(empty.StaticHtml())
    write_replay(experiment, tmp_path / "replay.html", logs=logs)
    # 2 s of page time: Chromium draws every animation frame of it in software, which on a
    # loaded machine took 35-75 s (and often over 200 s) for the default 8 s
    return (colour_counts(render_html_to_png(tmp_path / f"{name}.html", tmp_path / f"{name}.png",
                                             virtual_time_ms=2000, timeout=240.0))
            for name in ("empty", "replay"))


def test_the_ur10_replay_shows_the_robots_and_the_plans_ghost(tmp_path):
    experiment = Experiment(Ur10Case(), Ur10Scenario(cycles=1))
    experiment.solve()
    empty, replay = screenshots(tmp_path, experiment)
    assert max(empty.values()) < 20  # the check sees nothing on a page without models
    # blue (CI's joints) depends on the pose of the frame shown: 385-800 measured at 2 s
    assert replay["blue"] > 200 and replay["green"] > 500 and replay["orange"] > 500, replay


def test_the_joint_replay_shows_the_joints_and_the_plans_ghost(tmp_path, vsa_scenario):
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60)
    empty, replay = screenshots(tmp_path, experiment)
    assert max(empty.values()) < 20
    assert replay["green"] > 100 and replay["orange"] > 100, replay
