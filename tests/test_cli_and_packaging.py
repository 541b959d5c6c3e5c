"""The main job from the command line, and from a wheel installed into a fresh venv."""

import base64
import importlib.metadata
import json
import os
import pathlib
import re
import subprocess
import sys
import sysconfig
import zipfile

import numpy as np
import pytest

import cofc_drake
from cofc_drake.diagrams.cli import main

REPO = pathlib.Path(__file__).resolve().parents[1]
RESPONSE_KEYS = {"feedforward", "offline_gated_feedback", "analytic_law", "ci", "cii",
                 "baseline_unperturbed"}


def check_results(path: pathlib.Path, *, with_reference: bool):
    results = json.loads(path.read_text())
    assert {"problem", "solver", "responses"} <= set(results)
    solver = results["solver"]["vsa"]
    assert isinstance(solver["iterations"], int) and solver["iterations"] > 0
    assert isinstance(solver["cost"], float) and isinstance(solver["seconds"], float)
    assert (solver.get("reference_cost") is not None) == with_reference
    assert set(results["responses"]) == RESPONSE_KEYS
    for entry in results["responses"].values():
        assert isinstance(entry["cost"], float) and isinstance(entry["normalized"], float)
    assert results["responses"]["baseline_unperturbed"]["normalized"] == pytest.approx(1.0)
    return results


def test_vsa_job_writes_results_figure_and_replay(tmp_path, capsys):
    out = tmp_path / "vsa"
    assert main(["vsa", "--out", str(out), "--horizon", "2", "--max-iterations", "40", "--quiet"]) == 0
    results = check_results(out / "results.json", with_reference=True)
    assert results["problem"]["horizon"] == 2.0
    printed = capsys.readouterr().out
    assert "4 CI (17)-(18)" in printed and "normalised" in printed
    png = (out / "fig2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    html = (out / "replay.html").read_text()
    assert "meshcat" in html.lower() and len(html) > 100_000
    commands = [base64.b64decode(blob) for blob in
                re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]
    animations = [c for c in commands if b"set_animation" in c[:40]]
    assert len(animations) == 1
    for name in ("ci", "cii", "feedforward"):  # each run, its ghost, and its pulse marker
        assert b"/vsa/" + name.encode() + b"/link" in animations[0]
        assert b"/vsa/" + name.encode() + b"_plan/link" in animations[0]
        assert b"/vsa/" + name.encode() + b"/link/push" in animations[0]
    assert any(b"/vsa/ci/link/spring" in c for c in commands)
    assert 'id="cofc-legend"' in html and "the plan (ghost)" in html


def test_vsa_realtime_runs_cii_paced_to_the_wall_clock(tmp_path):
    out = tmp_path / "vsa_rt"
    assert main(["vsa", "--out", str(out), "--horizon", "1", "--max-iterations", "20", "--quiet",
                 "--no-reference", "--no-replay", "--realtime", "--cii-horizon-knots", "20"]) == 0
    realtime = json.loads((out / "results.json").read_text())["realtime"]["cii"]
    assert realtime["updates"] == 100 and 0 <= realtime["deadline_misses"] <= 100
    assert realtime["preparation_seconds"]["count"] >= 1
    assert realtime["wall_seconds"] >= 0.95  # paced: 1 s of simulated time takes at least ~1 s
    assert np.isfinite(realtime["summary"]["cost"]) and realtime["deterministic"] is not None


def test_every_help_text_is_plain(capsys):
    """Help is read in a terminal: no reStructuredText or Markdown markup from docstrings."""
    jobs = [*sorted(cofc_drake.cases()), "table1", "appendix", "sweep"]
    for argv in (["--help"], *[[job, "--help"] for job in jobs]):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 0
        text = capsys.readouterr().out
        assert text.startswith("usage: cofc-drake")
        for markup in ("``", ":class:", ":func:", "**", ".. "):
            assert markup not in text, f"{' '.join(argv)}: {markup!r} in the help"
        assert not re.search(r"`[A-Za-z_]", text), f"{' '.join(argv)}: a backquoted name in the help"


def test_the_version_is_the_installed_distributions(capsys):
    assert cofc_drake.__version__ == importlib.metadata.version("cofc-drake")
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"cofc-drake {importlib.metadata.version('cofc-drake')}"


def test_bad_arguments_exit_with_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["vsa", "--horizon", "abc"])
    assert info.value.code == 2
    assert "--horizon" in capsys.readouterr().err


BAD_INVOCATIONS = [
    (["vsa", "--horizon", "-1"], "horizon=-1.0"),
    (["vsa", "--horizon", "1e9"], "100,000,000,000 knots"),
    (["vsa", "--max-iterations", "0"], "got '0'"),
    (["vsa", "--cii-jacobian-reuse", "0"], "got '0'"),
    (["vsa", "--scenario", "missing.yaml"], "'missing.yaml' does not exist"),
    (["ur10", "--model-error-seed", "-1"], "seed=-1"),
    (["ur10", "--cycles", "abc"], "'abc'"),
    (["table1", "--steps", "0"], "got '0'"),
    (["sweep", "--case", "vsa", "--seed", "-1"], "got '-1'"),
    (["sweep", "--case", "vsa", "--controllers", "ci", "nosuch"], "got 'nosuch'"),
    (["sweep", "--case", "vsa", "--runs", "0"], "got '0'"),
    (["sweep", "--case", "vsa", "--local-cluster", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
    (["sweep", "--case", "nosuch"], "'nosuch'"),
    (["vsa", "--scenario-text", "{run: {solver: {max_iterations: -3}}}"], "max_iterations"),
    (["vsa", "--scenario-text", "{nosuch: 1}"], "nosuch"),
]


@pytest.mark.parametrize("argv, named", BAD_INVOCATIONS,
                         ids=lambda v: " ".join(v) if isinstance(v, list) else "")
def test_a_bad_invocation_is_one_line_naming_the_value_before_any_work(tmp_path, monkeypatch, capsys,
                                                                       argv, named):
    """Exit code 2, one line on stderr that names the bad value, and nothing written to --out."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    try:
        code = main([*argv, "--out", str(out), "--quiet"])
    except SystemExit as exit_:  # argparse's usage errors
        code = exit_.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert named in err.splitlines()[-1] and "Traceback" not in err
    assert not out.exists()


def test_wheel_installs_into_a_fresh_venv_and_runs_the_main_job(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels),
                    str(REPO)], check=True, timeout=600)
    wheel = next(wheels.glob("cofc_drake-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for shipped in ("cofc_drake/models/ur10/ur10.urdf", "cofc_drake/diagrams/ur10_plans/ur10_AB.npz",
                    "cofc_drake/diagrams/ur10_plans/ur10_BA.npz", "cofc_drake/py.typed"):
        assert shipped in names, f"the wheel lacks {shipped}"
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    # The dependencies come from this environment; the project itself only from the wheel.
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    # addsitedir (not a bare path) so that .pth files there, e.g. proxsuite's cmeel one, run.
    lines = [f"import site; site.addsitedir({d!r})" for d in sorted(deps)]
    pathlib.Path(site, "zz_cofc_test_deps.pth").write_text("\n".join(lines) + "\n")
    subprocess.run([python, "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True,
                   timeout=300)
    where = subprocess.run([python, "-c", "import cofc_drake.diagrams, cofc_drake.models as m;"
                            "import cofc_drake, importlib.resources as r; print(cofc_drake.__file__);"
                            "print(m.__file__); print(r.files('cofc_drake.models') / 'ur10' / 'ur10.urdf')"],
                           check=True, capture_output=True, text=True, cwd=tmp_path).stdout
    assert all(line.startswith(str(venv)) for line in where.split()), where
    assert pathlib.Path(where.split()[-1]).read_text().startswith("<?xml")  # package data shipped
    out = tmp_path / "job"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([venv / "bin" / "cofc-drake", "vsa", "--out", str(out), "--horizon", "1",
                    "--max-iterations", "10", "--no-reference", "--no-replay", "--quiet"],
                   check=True, timeout=600, cwd=tmp_path, env=env)
    check_results(out / "results.json", with_reference=False)
