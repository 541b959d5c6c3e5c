"""Renders a static Meshcat replay (or any HTML file) to PNG with a headless Chromium."""

from __future__ import annotations

import pathlib
import shutil
import subprocess
import tempfile

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
)
"""Flags for a closed network: without the background-networking ones Chromium keeps
trying to reach Google's hosts at start-up."""


def find_chromium() -> str:
    """Path of a Chromium executable; RuntimeError with the install hint if there is none."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    raise RuntimeError("no Chromium found on PATH; on Debian: apt-get install -y chromium")


def render_html_to_png(html_path, png_path, *, width: int = 900, height: int = 700,
                       virtual_time_ms: int = 8000, timeout: float = 90.0, retries: int = 2,
                       at_time: float | None = None, labels: bool = True) -> pathlib.Path:
    """Screenshots `html_path` after `virtual_time_ms` of page time (scripts run, WebGL draws).

    A replay of ours (`playback.page_with_legend`) opens paused at `at_time` [s of the run]
    when that is given (the page's address ends in ``#t=<at_time>``); without it the
    animation plays for the page time. `labels=False` hides the labels over its models.

    Chromium draws every animation frame of the page time in software, so the real time an
    attempt takes grows with `virtual_time_ms` and with the machine's load (the UR10 replay:
    4-14 s quiet, 35 s to over 200 s with every core busy, for 8 s of page time). Each
    attempt is killed after `timeout` seconds and retried up to `retries` more times.

    Raises:
        RuntimeError: no Chromium, or no screenshot after all attempts (with its stderr).
    """
    chromium = find_chromium()
    html_path = pathlib.Path(html_path).resolve()
    png_path = pathlib.Path(png_path).resolve()
    if not html_path.is_file():
        raise FileNotFoundError(f"no such HTML file: {html_path}")
    parts = ([] if at_time is None else [f"t={at_time:g}"]) + ([] if labels else ["labels=off"])
    fragment = "#" + "&".join(parts) if parts else ""
    errors = []
    for _attempt in range(retries + 1):
        png_path.unlink(missing_ok=True)
        with tempfile.TemporaryDirectory() as profile:
            command = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                       f"--window-size={width},{height}", f"--virtual-time-budget={virtual_time_ms}",
                       f"--screenshot={png_path}",
                       html_path.as_uri() + fragment]
            try:
                done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
                errors.append(done.stderr[-2000:])
            except subprocess.TimeoutExpired:
                errors.append(f"timed out after {timeout} s")
        if png_path.is_file() and png_path.stat().st_size > 0:
            return png_path
    raise RuntimeError(f"Chromium made no screenshot of {html_path} in {retries + 1} attempts; "
                       f"last error: {errors[-1] if errors else 'none'}")
