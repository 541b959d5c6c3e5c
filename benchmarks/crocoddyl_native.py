"""Sub-problem (26) in native crocoddyl, the peer its users run (benchmark-only).

`native/ur10_peer.cpp` writes the model (25) as a C++ differential action model; the
state, costs, Euler integrator, shooting problem and the solvers (BoxFDDP, BoxDDP) are
stock crocoddyl, so no knot calls back into Python. It is compiled on first use with g++
against the headers and libraries of the crocoddyl and pinocchio wheels (their cmeel
prefix; Eigen's headers from the ``cmeel-eigen`` wheel, in the bench extra) and cached
under ``~/.cache/cofc-drake/native-peer/`` by a hash of its source and flags. The first
build takes about two minutes.

The pinocchio model is the one `crocoddyl_ur10.pinocchio_model` builds for the Python
peer (gravity off, the rotors' inertia as armature), handed over in pinocchio's binary
format, so both peers integrate the same model.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

import crocoddyl
import numpy as np
from crocoddyl_ur10 import pinocchio_model  # benchmarks/, beside this file

from cofc_drake.diagrams.ur10_experiment import U_MAX, W_U, W_X, X_A, X_B

SOURCE = pathlib.Path(__file__).parent / "native" / "ur10_peer.cpp"
CACHE = pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "cofc-drake"
CACHE = CACHE / "native-peer"
SOLVERS = ("box_fddp", "box_ddp")


def cmeel_prefix() -> pathlib.Path:
    """The folder the crocoddyl wheel installed its headers and libraries under."""
    for parent in pathlib.Path(crocoddyl.__file__).resolve().parents:
        if parent.name == "cmeel.prefix":
            return parent
    raise RuntimeError(f"crocoddyl at {crocoddyl.__file__} is not a cmeel wheel: no headers to build against")


def _command(prefix: pathlib.Path, output: pathlib.Path) -> list[str]:
    include = prefix / "include"
    # The definitions crocoddyl's and pinocchio's CMake targets give their users; the same
    # optimisation level as a release build of crocoddyl, no -march (the wheels' ABI).
    return ["g++", "-std=c++17", "-O3", "-DNDEBUG", "-fopenmp", "-Wno-deprecated-declarations",
            "-DPINOCCHIO_ENABLE_COMPATIBILITY_WITH_VERSION_2", "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
            "-DBOOST_MPL_LIMIT_LIST_SIZE=30", "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
            "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
            "-DCROCODDYL_WITH_MULTITHREADING", "-DCROCODDYL_WITH_NTHREADS=1",
            f"-I{include}", f"-I{include / 'pinocchio' / 'deprecated'}", f"-I{include / 'eigen3'}",
            str(SOURCE), "-o", str(output), f"-L{prefix / 'lib'}", f"-Wl,-rpath,{prefix / 'lib'}",
            "-lcrocoddyl", "-lpinocchio_default", "-lboost_filesystem", "-lboost_serialization"]


def build() -> pathlib.Path:
    """The compiled peer, built now if its cache has no build of this source and prefix."""
    if shutil.which("g++") is None:
        raise RuntimeError("the native crocoddyl peer needs g++ (apt install g++)")
    prefix = cmeel_prefix()
    if not (prefix / "include" / "eigen3" / "Eigen" / "Core").exists():
        raise RuntimeError(f"no Eigen headers under {prefix / 'include'}: pip install cmeel-eigen")
    key = hashlib.sha256(SOURCE.read_bytes() + " ".join(_command(prefix, pathlib.Path("x"))).encode())
    executable = CACHE / key.hexdigest()[:16] / "ur10_peer"
    if executable.exists():
        return executable
    executable.parent.mkdir(parents=True, exist_ok=True)
    print(f"building the native crocoddyl peer ({SOURCE.name}, about two minutes) ...", flush=True)
    start = time.perf_counter()
    partial = executable.with_suffix(".partial")
    result = subprocess.run(_command(prefix, partial), capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"building {SOURCE} failed:\n{result.stderr[-4000:]}")
    partial.rename(executable)
    print(f"built {executable} in {time.perf_counter() - start:.0f} s", flush=True)
    return executable


def solve(name: str, time_step: float, horizon: float, *, solver: str = "box_fddp", threads: int = 1,
          initial_inputs=None, max_iterations: int = 20000, floor_repeats: int = 0) -> dict:
    """Solves sub-problem `name` ("AB" or "BA") natively from u = 0 and x = x0 at every knot
    (crocoddyl's usual start; from the roll-out of `initial_inputs` when given).

    Returns initial_cost (of the start's roll-out), cost, iterations, seconds (the solve
    alone, in the C++ process), converged, trace [(iteration, cost, seconds)], the inputs
    u, and with `floor_repeats` the medians of crocoddyl's phases at its solution
    ("phases": derivatives, backward, forward) and of the floor's at the same point
    ("floor")."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, not {solver!r}")
    if threads < 1:
        raise ValueError(f"threads must be at least 1, not {threads}")
    executable = build()
    start, target = (X_A, X_B) if name == "AB" else (X_B, X_A)
    num_knots = int(round(horizon / time_step))
    with tempfile.TemporaryDirectory() as folder:
        folder = pathlib.Path(folder)
        pinocchio_model().saveToBinary(str(folder / "model.bin"))
        lines = {"model": folder / "model.bin", "knots": num_knots, "time_step": repr(time_step),
                 "start": start, "target": target, "state_weights": np.diag(W_X[name]),
                 "input_weights": np.diag(W_U), "input_bound": U_MAX, "solver": solver,
                 "threads": threads, "max_iterations": max_iterations, "floor_repeats": floor_repeats}
        if initial_inputs is not None:
            np.savetxt(folder / "initial.txt", np.asarray(initial_inputs, dtype=float), fmt="%.17g")
            lines["initial_inputs"] = folder / "initial.txt"
        text = "\n".join(f"{key} " + (" ".join(f"{v:.17g}" for v in value) if isinstance(value, np.ndarray)
                                      else str(value)) for key, value in lines.items())
        (folder / "input.txt").write_text(text + "\n")
        # the wheels' libraries find their own dependencies through the Python module's
        # loading, not their run paths: a process of its own needs the prefix on its path
        env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(
            filter(None, [str(cmeel_prefix() / "lib"), os.environ.get("LD_LIBRARY_PATH")])))
        run = subprocess.run([str(executable), str(folder / "input.txt"), str(folder / "us.txt")],
                             capture_output=True, text=True, env=env)
        if run.returncode != 0:
            raise RuntimeError(f"the native peer failed ({run.returncode}): {run.stderr.strip()}")
        result = json.loads(run.stdout)
        result["u"] = np.loadtxt(folder / "us.txt").reshape(num_knots, 6)
    if result["threads"] != threads:
        print(f"warning: crocoddyl ran on {result['threads']} threads, not {threads}", file=sys.stderr)
    result["trace"] = [tuple(point) for point in result["trace"]]
    return result
