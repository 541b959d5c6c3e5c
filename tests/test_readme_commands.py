"""The README's shell commands, typed in the order printed, in a fresh folder.

Taken in document order: every ``cofc-drake`` line of a ``bash`` block, and every inline
`` `cofc-drake <job> --option ...` `` of the prose (a bare `` `cofc-drake ur10` `` is a
name, not an example). Left out: lines with ``...`` or a file the reader writes
(``my_ur10.yaml``), and ``<placeholders>``. The long ones run shortened, as `SHORTER`
says (fewer cycles, runs or timing steps; the paper's joint at its full horizon).
"""

import json
import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS_DOC = ROOT / "docs" / "results.md"
# a README command -> the arguments added to run it shortened
SHORTER = {
    "cofc-drake ur10 --out out/ur10": ["--cycles", "1"],
    "cofc-drake table1 --out out/table1": ["--case", "vsa", "--quick", "--steps", "2"],
}
RUNS = ("--runs", "50")  # the sweep's, run with 4


def readme_commands() -> list[str]:
    """The README's cofc-drake commands in document order (see the module's docstring)."""
    text = README.read_text()
    found = []  # (offset, command)
    for block in re.finditer(r"```bash\n(.*?)```", text, re.S):
        for line in block.group(1).splitlines():
            command = line.split("#")[0].strip()
            if "cofc-drake " in command:
                found.append((block.start(), command[command.index("cofc-drake "):]))
    for span in re.finditer(r"`(cofc-drake [a-z0-9_]+ --[^`]*)`", text):
        found.append((span.start(), span.group(1)))
    commands = [c for _, c in sorted(found, key=lambda item: item[0])]
    return [c for c in commands if "..." not in c and "<" not in c and "my_" not in c]


def shortened(command: str) -> list[str]:
    args = shlex.split(command)
    args += SHORTER.get(command, [])
    if args[1] == "sweep" and RUNS[0] in args:
        args[args.index(RUNS[0]) + 1] = "4"
    return args


def documented_keys() -> set[str]:
    """The keys named in the first column of docs/results.md's tables (a `plan` table names
    them in its second)."""
    keys = set()
    for row in RESULTS_DOC.read_text().splitlines():
        cells = [c.strip() for c in row.strip().strip("|").split("|")] if row.startswith("|") else []
        for cell in cells[:2]:
            keys.update(re.findall(r"`([a-z_0-9]+)`", cell))
    return keys


def result_keys(results: dict) -> set[str]:
    """The keys a report wrote that docs/results.md must name: the top level, each solver
    entry and its start records, the plan, each response (the scenario's own fields are
    scenario.yaml's, documented by their dataclasses)."""
    keys = set(results)
    for entry in results["solver"].values():
        keys |= set(entry)
        for record in entry["starts"] + entry["refinements"]:
            keys |= set(record)
    keys |= set(results["plan"])
    for entry in results["responses"].values():
        keys |= set(entry)
    return keys


@pytest.fixture(scope="module")
def typed(tmp_path_factory):
    """Runs every README command in order in one fresh folder; returns (folder, [(command,
    completed process)])."""
    folder = tmp_path_factory.mktemp("readme")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    done = []
    for command in readme_commands():
        args = shortened(command)
        executable = [sys.executable, "-m", "cofc_drake.diagrams.cli", *args[1:]]
        process = subprocess.run(executable, cwd=folder, env=env, stdin=subprocess.DEVNULL,
                                 capture_output=True, text=True, timeout=900)
        done.append((command, process))
        if process.returncode != 0:
            break
    return folder, done


def test_the_readme_has_the_commands_this_test_expects():
    commands = readme_commands()
    assert commands[0] == "cofc-drake vsa --out out/vsa"  # the quickstart's
    assert "cofc-drake vsa --horizon 3 --max-iterations 100" in commands  # the quick look
    assert "cofc-drake vsa --scenario out/vsa/scenario.yaml" in commands  # the round trip
    assert commands.index("cofc-drake vsa --horizon 3 --max-iterations 100") > 0
    assert all(command in commands for command in SHORTER)


def test_the_readmes_commands_work_in_the_order_printed(typed):
    folder, done = typed
    assert len(done) == len(readme_commands())
    for command, process in done:
        assert process.returncode == 0, f"{command}:\n{process.stdout[-2000:]}\n{process.stderr[-3000:]}"
    # the quick look went to its own folder; out/vsa still holds the quickstart's run
    quickstart = json.loads((folder / "out" / "vsa" / "results.json").read_text())
    assert quickstart["problem"]["horizon"] == 10.0
    quick = [p for p in (folder / "out").glob("vsa-*/results.json")]
    assert len(quick) == 1 and json.loads(quick[0].read_text())["problem"]["horizon"] == 3.0


def test_the_terminal_output_is_plain_and_meshcat_starts_only_when_asked(typed):
    _, done = typed
    for command, process in done:
        output = process.stdout + process.stderr
        assert "\x1b[" not in output and "\r" not in output, f"{command}: escape codes or redrawn bars"
        if "--meshcat" in command:  # the live view's address, and its legend in words
            assert "Meshcat listening at http://127.0.0.1:" in output, command
            legend = (r"left to right: CI \(17\)-\(18\) \(blue\), feed-forward \(grey\); "
                      r"the plan \(ghost\): orange")
            assert re.search(legend, output), command
        else:
            assert "Meshcat listening" not in output and "listening for connections" not in output, command
    # each solve closes on its final figure: one refinement's line, or that of several at once
    ending = re.compile(r"^(solve on \d+ knots: (converged|max iterations|no descent) after \d+ iterations, "
                        r"cost \S+ \(\d|refining \d+ starts on \d+ knots, \d+ workers: costs \S+ \()")
    lines = [line for _, p in done for line in p.stderr.splitlines()]
    closing = [line for line in lines if line.startswith(("solve on ", "refining "))]
    assert closing and all(ending.match(line) for line in closing), closing
    assert not [line for line in lines if line.startswith("0 ")], "a stage of nothing printed a line"


def test_every_key_of_a_report_is_documented_with_its_meaning(typed):
    folder, _ = typed
    documented = documented_keys()
    for path in [folder / "out" / "vsa" / "results.json", folder / "out" / "ur10" / "results.json"]:
        results = json.loads(path.read_text())
        missing = sorted(result_keys(results) - documented)
        assert not missing, f"{path.parent.name}: keys not in docs/results.md: {missing}"
        assert results["task_error_measures"]  # one name for what task_error means, per case
    ur10 = json.loads((folder / "out" / "ur10" / "results.json").read_text())
    for entry in ur10["solver"].values():  # the shipped plans: loaded, their old solve time apart
        assert entry["from_cache"] and entry["cached_solve_seconds"] > entry["seconds"]
    # the default plan keeps the URDF's joint limits; every response's first trip is reported
    assert ur10["plan"]["limit_trip"] is None and ur10["plan"]["velocity_limit_exceeded_fraction"] == 0
    assert ur10["responses"] and all("limit_trip" in entry for entry in ur10["responses"].values())
    run = next(process for command, process in typed[1] if command.startswith("cofc-drake ur10 --out"))
    assert "the offline plan itself exceeds" not in run.stdout + run.stderr
