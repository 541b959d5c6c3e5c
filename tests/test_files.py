"""Output files: atomic, never through a symlink, named in errors; a results directory of
another configuration is not overwritten silently."""

import json

import pytest

from cofc_drake.diagrams.cli import main
from cofc_drake.files import open_for_appending, write_text_atomically
from cofc_drake.jobs import sweep


def test_a_planted_symlink_is_replaced_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    link = tmp_path / "results.json"
    link.symlink_to(victim)
    write_text_atomically(link, "{}")
    assert victim.read_text() == "precious"
    assert not link.is_symlink() and link.read_text() == "{}"
    assert oct(link.stat().st_mode & 0o777) == oct(0o644)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


@pytest.mark.parametrize("dangling", [False, True])
def test_records_are_never_appended_through_a_symlink(tmp_path, dangling):
    """A sweep's runs.jsonl that is a link (to a file, or dangling) is refused before any run:
    the target is neither written nor created."""
    victim = tmp_path / "victim.txt"
    if not dangling:
        victim.write_text("precious\n")
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "runs.jsonl").symlink_to(victim)
    calls = []
    with pytest.raises(OSError, match=r"runs.jsonl: it is a symbolic link .*victim.txt"):
        sweep.run_sweep([{"run": 0, "seed": 1}], out, executor=sweep.SerialExecutor(), progress=False,
                        function=lambda task: calls.append(task) or {"run": 0, "seed": 1})
    assert calls == []
    assert victim.exists() != dangling and (dangling or victim.read_text() == "precious\n")
    with open_for_appending(tmp_path / "plain.jsonl") as stream:  # a plain file is appended to
        stream.write("a\n")
    with open_for_appending(tmp_path / "plain.jsonl") as stream:
        stream.write("b\n")
    assert (tmp_path / "plain.jsonl").read_text() == "a\nb\n"


def test_an_unwritable_place_is_named(tmp_path):
    with pytest.raises(OSError, match=f"cannot write {tmp_path / 'missing' / 'x.json'}"):
        write_text_atomically(tmp_path / "missing" / "x.json", "{}")


def test_the_report_refuses_another_configurations_results_and_an_empty_out(tmp_path, capsys):
    out = tmp_path / "vsa"
    quick = ["vsa", "--out", str(out), "--horizon", "1", "--max-iterations", "10", "--no-reference",
             "--no-replay", "--quiet", "--controller", "feedforward"]
    assert main(quick) == 0
    assert main(quick) == 0  # the same configuration again: fine
    first = json.loads((out / "results.json").read_text())
    other = [*quick[:4], "2", *quick[5:]]
    assert main(other) == 2
    error = capsys.readouterr().err
    assert "another configuration (fingerprints.vsa, horizon differ)" in error and "--overwrite" in error
    assert json.loads((out / "results.json").read_text()) == first  # untouched
    assert main([*other, "--overwrite"]) == 0
    assert json.loads((out / "results.json").read_text())["problem"]["horizon"] == 2.0
    with pytest.raises(SystemExit) as exit_info:
        main(["vsa", "--out", "", "--quiet"])
    assert exit_info.value.code == 2 and "--out=''" in capsys.readouterr().err


def test_an_unwritable_out_is_found_before_the_solve(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert main(["vsa", "--out", str(blocker / "out"), "--quiet", "--no-reference"]) == 2
    error = capsys.readouterr().err
    assert str(blocker / "out") in error and len(error.strip().splitlines()) == 1


def test_an_interrupted_report_leaves_only_its_own_files(tmp_path, monkeypatch):
    from cofc_drake.diagrams.vsa_case_study import VsaCase

    out = tmp_path / "vsa"
    quick = ["vsa", "--out", str(out), "--horizon", "1", "--max-iterations", "10", "--no-reference",
             "--no-replay", "--quiet", "--controller", "feedforward"]
    assert main(quick) == 0
    assert {"results.json", "fig2.png", "solution.npz", "scenario.yaml"} <= {p.name for p in out.iterdir()}
    started = (out / "results.json").stat().st_mtime

    def interrupted(self, experiment, logs, path):
        raise KeyboardInterrupt

    monkeypatch.setattr(VsaCase, "plot", interrupted)
    assert main(quick) == 130  # a Ctrl-C is one line and exit status 130, not a traceback
    left = {p.name: p.stat().st_mtime for p in out.iterdir()}
    assert "solution.npz" not in left and "fig2.png" not in left  # the old ones went first
    assert all(mtime >= started for mtime in left.values())  # whatever is there is the new run's
