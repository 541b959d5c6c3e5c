"""What every benchmark here shares: the machine it ran on and where its JSON goes."""

from __future__ import annotations

import json
import pathlib
import platform


def machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor(),
            "python": platform.python_version()}


def write(results: dict, path) -> pathlib.Path:
    """Writes `results` as indented JSON to `path` (creating its folder) and says so."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))
    print(f"wrote {path}")
    return path
