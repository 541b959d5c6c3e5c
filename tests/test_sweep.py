"""Monte Carlo sweeps: seeded draws, resume, corrupt records."""

import concurrent.futures
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import vsa_experiment_for

from cofc_drake._validation import pool_size
from cofc_drake.diagrams.cli import main
from cofc_drake.diagrams.ur10_experiment import Ur10Case, Ur10Scenario
from cofc_drake.diagrams.vsa_case_study import VsaCase
from cofc_drake.experiment import Experiment, save_scenario, with_changes
from cofc_drake.jobs import sweep, table1
from cofc_drake.perturbations import PulseDistribution
from cofc_drake.solvers.starts import forked_map
from cofc_drake.visualization.vsa_meshcat import start_meshcat


@pytest.fixture(scope="module")
def tasks(vsa_scenario):
    distribution = PulseDistribution(count=1, start=[0.3, 1.2], duration=[0.1, 0.3])
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60, sweep=distribution)
    return sweep.make_tasks(experiment, 4, 11, ["feedforward", "ci"])


def strip(records):
    """Records without their wall times (which differ run to run)."""
    return {run: {k: v for k, v in r.items() if k != "wall_seconds"} for run, r in records.items()}


def test_process_pool_equals_the_serial_run_and_every_run_sees_one_draw(tasks, tmp_path):
    pooled = sweep.run_sweep(tasks, tmp_path / "pool", workers=2, progress=False)
    serial = sweep.run_sweep(tasks, tmp_path / "serial", executor=sweep.SerialExecutor(), progress=False)
    assert strip(pooled) == strip(serial)
    assert sorted(pooled) == [0, 1, 2, 3]
    draws = {json.dumps(r["draws"]) for r in pooled.values()}
    assert len(draws) == 4  # each run its own draw, shared by both controllers
    for record in pooled.values():
        assert set(record["controllers"]) == {"feedforward", "ci"}
        assert all(c["bound_violations"] == 0 for c in record["controllers"].values())


def test_interrupted_sweep_resumes_without_recomputing_or_duplicating(tasks, tmp_path):
    out = tmp_path / "resume"
    sweep.run_sweep(tasks[:2], out, executor=sweep.SerialExecutor(), progress=False)  # "interrupted"
    calls = []

    def counting(task):
        calls.append(task["run"])
        return sweep.run_task(task)

    records = sweep.run_sweep(tasks, out, executor=sweep.SerialExecutor(), progress=False, function=counting)
    assert sorted(calls) == [2, 3]  # only the missing runs
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["run"] for line in lines) == [0, 1, 2, 3]
    assert sorted(records) == [0, 1, 2, 3]


def test_a_corrupt_record_is_an_error_naming_the_line(tasks, tmp_path):
    out = tmp_path / "corrupt"
    sweep.run_sweep(tasks[:1], out, executor=sweep.SerialExecutor(), progress=False)
    with (out / "runs.jsonl").open("a") as stream:
        stream.write('{"run": 1, "seed": \n')
    with pytest.raises(ValueError, match=r"runs.jsonl:2 is not a complete sweep record"):
        sweep.run_sweep(tasks, out, executor=sweep.SerialExecutor(), progress=False)


def test_another_sweeps_file_is_refused(tasks, tmp_path):
    out = tmp_path / "other"
    sweep.run_sweep(tasks[:1], out, executor=sweep.SerialExecutor(), progress=False)
    changed = [dict(tasks[0], seed=tasks[0]["seed"] + 1)]
    with pytest.raises(ValueError, match="another sweep's file"):
        sweep.run_sweep(changed, out, executor=sweep.SerialExecutor(), progress=False)


def test_summary_and_plot(tasks, tmp_path):
    records = sweep.run_sweep(tasks, tmp_path / "s", executor=sweep.SerialExecutor(), progress=False)
    summary = sweep.summarize(records, success_threshold=5.0)
    assert set(summary) == {"feedforward", "ci"}
    for entry in summary.values():
        assert entry["runs"] == 4 and entry["bound_violations"] == 0
        assert entry["normalized_median"] <= entry["normalized_p90"]
    sweep.plot(records, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_a_local_dask_cluster_on_loopback_gives_the_process_pool_records(tasks, tmp_path):
    """A real LocalCluster: scheduler, workers and dashboard on 127.0.0.1 only."""
    import distributed  # in the test extra
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                  protocol="tcp") as cluster, distributed.Client(cluster) as client:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        on_dask = sweep.run_sweep(tasks, tmp_path / "dask", executor=client.get_executor(),
                                  progress=False)
    pooled = sweep.run_sweep(tasks, tmp_path / "pool", workers=2, progress=False)
    assert strip(on_dask) == strip(pooled)


def test_a_worker_killed_mid_sweep_loses_no_run_and_repeats_none(tasks, tmp_path):
    """Dask reruns the killed worker's tasks elsewhere; each run is recorded once."""
    import distributed

    many = [dict(tasks[i % len(tasks)], run=i, seed=sweep.run_seed(5, i)) for i in range(12)]
    killed = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                  protocol="tcp") as cluster, distributed.Client(cluster) as client:

        def kill_one(record):
            if not killed:
                nanny = next(iter(cluster.workers.values()))
                nanny.process.process.kill()  # the worker process dies; its nanny restarts it
                killed.append(record["run"])

        records = sweep.run_sweep(many, tmp_path / "killed", executor=client.get_executor(),
                                  progress=False, on_record=kill_one)
    assert killed
    lines = (tmp_path / "killed" / "runs.jsonl").read_text().splitlines()
    runs = [json.loads(line)["run"] for line in lines]
    assert sorted(runs) == list(range(12)) and sorted(records) == list(range(12))


def test_ur10_runs_draw_a_model_error_and_pulses(tmp_path):
    experiment = Experiment(Ur10Case(), Ur10Scenario(cycles=1))
    experiment.solve()
    tasks = sweep.make_tasks(experiment, 2, 4, ["feedforward", "ci"])
    records = sweep.run_sweep(tasks, tmp_path / "ur10", executor=sweep.SerialExecutor(), progress=False)
    seeds = {r["draws"]["model_error_seed"] for r in records.values()}
    assert len(seeds) == 2  # each run its own robot
    for record in records.values():
        assert len(record["draws"]["pulses"]) == 2
        ci, ff = record["controllers"]["ci"], record["controllers"]["feedforward"]
        assert ci["bound_violations"] == 0 and ff["bound_violations"] == 0
        assert len(ci["terminal_errors"]) == 2
        assert ci["task_error"] < ff["task_error"]
    summary = sweep.summarize(records, success_threshold=Ur10Case.success_threshold)
    assert summary["ci"]["runs"] == 2


def test_the_scenario_sets_the_distributions_and_the_cli_names_mistakes(tmp_path, capsys):
    scenario = with_changes(Ur10Scenario(), sweep=PulseDistribution(
        count=1, start=[0.5, 3.0], duration=[0.1, 0.2], amplitude=[-5.0, 5.0],
        scale=[1, 1, 1, 0.2, 0.2, 0.2]))
    scenario = dataclasses.replace(scenario, model_error=dataclasses.replace(scenario.model_error,
                                                                              mass_spread=0.1))
    drawn, draws = Experiment(Ur10Case(), scenario).drawn(np.random.default_rng(0))
    assert len(draws["pulses"]) == 1 and abs(draws["pulses"][0]["amplitude"][4]) <= 1.0  # 0.2 x 5 Nm
    assert drawn.scenario.model_error.mass_spread == 0.1
    assert drawn.scenario.model_error.seed == draws["model_error_seed"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("run:\n  sweep:\n    count: 1\n    noise: 3\n")
    assert main(["sweep", "--case", "vsa", "--scenario", str(bad), "--out", str(tmp_path / "s"),
                 "--quiet"]) == 2
    message = capsys.readouterr().err
    assert "bad.yaml: not a VsaScenario scenario" in message and "Traceback" not in message
    assert len(message.strip().splitlines()) == 1
    bad.write_text("{{{")
    assert main(["sweep", "--case", "vsa", "--scenario", str(bad), "--out", str(tmp_path / "s"),
                 "--quiet"]) == 2
    message = capsys.readouterr().err
    assert "bad.yaml: not a VsaScenario scenario" in message and len(message.strip().splitlines()) == 1
    bad.write_text("run:\n  sweep:\n    start: [5.0, 1.0]\n")
    with pytest.raises(ValueError, match=r"start must be \[low, high\]"):
        main(["--debug", "sweep", "--case", "vsa", "--scenario", str(bad), "--out", str(tmp_path / "s"),
              "--quiet"])
    save_scenario(scenario, tmp_path / "ur10.yaml")  # a saved scenario is a valid --scenario
    assert "mass_spread: 0.1" in (tmp_path / "ur10.yaml").read_text()


def test_a_sweep_directory_knows_its_configuration_and_one_writer(tmp_path, vsa_scenario, capsys):
    distribution = PulseDistribution(count=1, start=[0.3, 1.2], duration=[0.1, 0.3])
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60, sweep=distribution)
    out = tmp_path / "s"
    sweep.run(out, experiment, runs=2, seed=3, controllers=["feedforward"], workers=1, progress=False)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["runs"] == 2 and manifest["controllers"] == ["feedforward"]
    # resuming with other controllers, seed or pulses is refused and names what differs
    with pytest.raises(ValueError, match="controllers, seed differ"):
        sweep.run(out, experiment, runs=2, seed=4, controllers=["ci"], workers=1, progress=False)
    other = experiment.replace(sweep=PulseDistribution(count=2))
    with pytest.raises(ValueError, match=r"scenario\.run\.sweep\.count"):
        sweep.run(out, other, runs=2, seed=3, controllers=["feedforward"], workers=1, progress=False)
    # unless asked to start afresh: the old records and manifest are kept as a generation
    first = (out / "runs.jsonl").read_text()
    sweep.run(out, experiment, runs=2, seed=4, controllers=["ci"], workers=1, progress=False, force_new=True)
    assert (out / "runs.jsonl.replaced.1").read_text() == first
    assert json.loads((out / "manifest.json.replaced.1").read_text())["seed"] == 3
    assert {json.loads(line)["seed"] for line in (out / "runs.jsonl").read_text().splitlines()} == {
        sweep.run_seed(4, 0), sweep.run_seed(4, 1)}
    # a second --force-new keeps the first kept set whole and adds the next generation
    second = (out / "runs.jsonl").read_text()
    sweep.run(out, experiment, runs=2, seed=5, controllers=["ci"], workers=1, progress=False, force_new=True)
    assert (out / "runs.jsonl.replaced.1").read_text() == first
    assert (out / "runs.jsonl.replaced.2").read_text() == second
    # a second writer is refused while the first holds the lock
    with sweep.SweepLock(out):
        with pytest.raises(ValueError, match=f"another sweep \\(process {os.getpid()}\\)"):
            sweep.run(out, experiment, runs=2, seed=5, controllers=["ci"], workers=1, progress=False)
    assert not (out / ".lock").exists()


def test_records_without_a_manifest_are_refused_unless_adopted(tmp_path, vsa_scenario):
    distribution = PulseDistribution(count=1, start=[0.3, 1.2], duration=[0.1, 0.3])
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60, sweep=distribution)
    out = tmp_path / "s"
    sweep.run(out, experiment, runs=1, seed=3, controllers=["feedforward"], workers=1, progress=False)
    (out / "manifest.json").unlink()
    with pytest.raises(ValueError, match="runs.jsonl has records but .* has no manifest.json"):
        sweep.run(out, experiment, runs=2, seed=3, controllers=["feedforward"], workers=1, progress=False)
    kept = (out / "runs.jsonl").read_text()
    records = sweep.run(out, experiment, runs=2, seed=3, controllers=["feedforward"], workers=1,
                        progress=False, adopt_records=True)
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert lines[0] == kept.strip() and len(lines) == 2  # run 0 reused as it was, run 1 made
    assert records["feedforward"]["runs"] == 2
    assert (out / "manifest.json").exists()
    # records without a manifest for other controllers are incomplete for this sweep, adopted or not
    (out / "manifest.json").unlink()
    with pytest.raises(ValueError, match=r"runs.jsonl:1 is not a complete sweep record \(controller 'ci'"):
        sweep.run(out, experiment, runs=2, seed=3, controllers=["ci"], workers=1, progress=False,
                  adopt_records=True)


def _hold_the_lock(out, write_pid: bool):
    """A separate process that takes ``out/.lock`` as a sweep would (or, with `write_pid`
    False, stops between taking it and writing its id) and then sleeps."""
    script = ("import fcntl, os, sys, time\n"
              f"d = os.open({str(out / '.lock')!r}, os.O_RDWR | os.O_CREAT, 0o644)\n"
              "fcntl.flock(d, fcntl.LOCK_EX)\n"
              f"{'os.write(d, str(os.getpid()).encode())' if write_pid else 'pass'}\n"
              "print('held', flush=True)\n"
              "time.sleep(600)\n")
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_the_sweep_lock_is_atomic_and_survives_a_reused_process_id(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    # a holder paused after taking the lock, before writing its id, still keeps others out
    holder = _hold_the_lock(out, write_pid=False)
    try:
        with pytest.raises(ValueError, match=r"another sweep \(process unknown\)"):
            sweep.SweepLock(out).__enter__()
    finally:
        holder.kill()
        holder.wait()
    # a killed holder leaves a lock file but holds no lock: the next sweep takes it
    holder = _hold_the_lock(out, write_pid=True)
    holder.kill()
    holder.wait()
    assert (out / ".lock").read_text() == str(holder.pid)
    with sweep.SweepLock(out):
        assert (out / ".lock").read_text() == str(os.getpid())
    # a left-over id that now belongs to a live, unrelated process (here this test's parent)
    # does not block a resume
    (out / ".lock").write_text(str(os.getppid()))
    with sweep.SweepLock(out):
        pass
    assert not (out / ".lock").exists()


@pytest.mark.parametrize("line, message", [
    ('{"run": 9, "seed": 1, "controllers": {}}', r"has run 9, outside this sweep's range\(0, 2\)"),
    ('{"run": -1, "seed": 1, "controllers": {}}', "has run -1"),
    ('{"run": "1", "seed": 1, "controllers": {}}', "run and seed must be integers"),
    ('{"run": 0, "seed": 1, "controllers": {}}', "controller 'feedforward' is missing"),
    ('{"run": 0, "seed": 1, "controllers": []}', "controllers is a list, not an object"),
    ('{"run": 0, "seed": 1, "controllers": {"feedforward": {"cost": 1, "normalized": "low"}}}',
     "feedforward.normalized is 'low', not a number"),
    ('{"run": 0, "seed": 1, "controllers": {"feedforward": 3}}', "feedforward.cost is None"),
    ('[1, 2]', "a list, not an object"),
    ('{"seed": 1}', "no 'run'"),
])
def test_records_outside_the_sweep_are_found_before_any_solve(tmp_path, line, message, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / "runs.jsonl").write_text(line + "\n")
    experiment = sweep_experiment_that_must_not_solve()
    with pytest.raises(ValueError, match=message):
        sweep.run(out, experiment, runs=2, seed=0, controllers=["feedforward"], workers=1, progress=False)
    # the command says it on one line, with no traceback
    assert main(["sweep", "--case", "vsa", "--out", str(out), "--runs", "2", "--controllers", "feedforward",
                 "--quiet"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "runs.jsonl" in error and "Traceback" not in error


def sweep_experiment_that_must_not_solve():
    class NoSolve(Experiment):
        def solve(self, **kwargs):
            raise AssertionError("the records file is checked before any solve")

    return NoSolve(VsaCase())


def _gone(pid: int, seconds: float = 10.0) -> bool:
    for _ in range(int(seconds / 0.1)):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)
    return False


def test_pool_workers_die_with_the_sweep(tmp_path):
    """The sweep's process killed (SIGKILL): its pool workers end too."""
    script = tmp_path / "parent.py"
    script.write_text(
        "import os, time\n"
        "from cofc_drake.pools import process_pool\n"
        "with process_pool(1, 2) as pool:\n"
        "    print(pool.submit(os.getpid).result(), flush=True)\n"
        "    pool.submit(time.sleep, 600)\n"
        "    time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=30)
    assert _gone(worker), f"worker {worker} outlived its sweep"


def test_ctrl_c_ends_a_sweep_at_once_on_one_line_and_leaves_nothing_behind(tmp_path):
    """Ctrl-C, as a terminal sends it (SIGINT to the job's whole process group), while pool
    workers run tasks: the job ends within seconds, says so on one line, its workers are
    gone, no temporary file is left, and the records written so far resume. The job starts
    with SIGINT at its default action, as a terminal's job does, even when this test runs
    where SIGINT is ignored (a background job of a script, whose children inherit that)."""
    scenario = tmp_path / "quick.yaml"
    scenario.write_text("horizon: 1.0\nrun:\n  solver:\n    max_iterations: 10\n    starts: [zero]\n"
                        "    random_starts: 0\n  sweep:\n    count: 1\n    start: [0.2, 0.6]\n")
    out = tmp_path / "s"
    command = [sys.executable, "-m", "cofc_drake.diagrams.cli", "sweep", "--case", "vsa", "--scenario",
               str(scenario),
               "--runs", "200", "--workers", "2", "--controllers", "feedforward", "ci", "--out", str(out),
               "--quiet"]
    job = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for _ in range(1200):  # until the first record is written, with workers busy on the next
            if (out / "runs.jsonl").exists() and (out / "runs.jsonl").read_text().count("\n") >= 1:
                break
            time.sleep(0.1)
        else:
            pytest.fail("the sweep wrote no record in 120 s")
        workers = [int(pid) for pid in subprocess.run(["pgrep", "-P", str(job.pid)], capture_output=True,
                                                      text=True).stdout.split()]
        assert workers, "the sweep has no pool workers"
        sent = time.perf_counter()
        os.killpg(job.pid, signal.SIGINT)
        _, error = job.communicate(timeout=60)
        took = time.perf_counter() - sent
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
    assert job.returncode == 130, error
    assert error.strip().count("\n") == 0 and "interrupted" in error and "Traceback" not in error, error
    assert took < 30, f"the sweep took {took:.0f} s to stop"
    assert all(_gone(pid) for pid in workers)
    assert not [path.name for path in out.iterdir() if path.name.endswith(".tmp") or ".tmp." in path.name]
    records = sweep.read_records(out / "runs.jsonl", runs=200, controllers=["feedforward", "ci"])
    assert records  # whole records only, and the same command would resume from them


def test_the_cli_starts_a_loopback_dask_cluster(tmp_path, capsys):
    scenario = tmp_path / "quick.yaml"
    scenario.write_text("horizon: 1.0\nrun:\n  solver:\n    max_iterations: 10\n    starts: [zero]\n"
                        "    random_starts: 0\n  sweep:\n    count: 1\n    start: [0.2, 0.6]\n")
    assert main(["sweep", "--case", "vsa", "--scenario", str(scenario), "--local-cluster", "2", "--runs", "2",
                 "--controllers", "feedforward", "ci", "--out", str(tmp_path / "s"), "--quiet"]) == 0
    captured = capsys.readouterr()
    printed = captured.out
    assert "scheduler tls://127.0.0.1:" in printed and "dashboard http://127.0.0.1:" in printed
    assert len((tmp_path / "s" / "runs.jsonl").read_text().splitlines()) == 2
    assert "ERROR" not in captured.err  # the client is closed before the cluster


def test_a_process_without_the_runs_credentials_cannot_use_the_local_cluster():
    """The local cluster speaks TLS with this run's credentials: a plain client of another
    local process is refused, one with the credentials runs a task."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1",
                                  dashboard_address=None, security=True) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tls://")
        with pytest.raises((OSError, TimeoutError, ValueError)):
            distributed.Client(address.replace("tls://", "tcp://"), timeout=3)
        stranger = distributed.security.Security.temporary()  # TLS, but not this run's credentials
        with pytest.raises((OSError, TimeoutError)):
            distributed.Client(address, security=stranger, timeout=3)
        with distributed.Client(address, security=cluster.security) as client:
            assert client.submit(sum, [1, 2]).result() == 3


def test_a_sweep_and_table1_replay_their_runs_in_a_live_meshcat(tmp_path, vsa_scenario):
    """With a Meshcat, the sweep replays run 0 (its draw) and Table I its closed loops there,
    and each writes the page: the runs and their plan ghosts are in the recording."""
    distribution = PulseDistribution(count=1, start=[0.3, 1.2], duration=[0.1, 0.3])
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60, sweep=distribution)
    sweep.run(tmp_path / "s", experiment, runs=1, seed=3, controllers=["feedforward", "ci"], workers=1,
              progress=False, meshcat=start_meshcat())
    page = (tmp_path / "s" / "replay_run0.html").read_text()
    assert 'id="cofc-legend"' in page and "4 CI (17)-(18)" in page and "1 feed-forward" in page
    table1.run(tmp_path / "t", [experiment], steps=1, progress=False, horizons={"vsa": [5]},
               meshcat=start_meshcat())
    page = (tmp_path / "t" / "replay_vsa.html").read_text()
    assert "5 CII (19)-(21)" in page and "the plan (ghost)" in page


@pytest.fixture
def pool_sizes(monkeypatch):
    """The sizes of the process pools made while the test runs, in order."""
    sizes = []
    real = concurrent.futures.ProcessPoolExecutor

    def recording(max_workers=None, **kwargs):
        sizes.append(max_workers)
        return real(max_workers=max_workers, **kwargs)

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", recording)
    return sizes


def test_a_pool_never_has_more_workers_than_runs_or_cores(tasks, tmp_path, pool_sizes):
    """`--workers 24` for one run forks one process; 100000 for many runs, one per core."""
    cores = len(os.sched_getaffinity(0))
    assert pool_size(24, 1) == 1 and pool_size(100_000, 50) == cores and pool_size(0, 5) == 1
    records = sweep.run_sweep(tasks[:1], tmp_path / "one", workers=24, progress=False)
    assert pool_sizes == [1] and sorted(records) == [0]


def test_a_multi_start_pool_never_has_more_workers_than_starts_or_cores(pool_sizes):
    """`start_workers: 24` for 2 starts forks 2 processes (the issue saw 24), whose results
    are those of the serial run."""
    assert forked_map(lambda i: i * i, 2, workers=24) == [0, 1]
    assert pool_sizes == [min(2, len(os.sched_getaffinity(0)))]
