"""Simulator-based regression tests: golden closed-loop runs and invariant checks.

A golden is one recorded run (`RunLog`: times, states, inputs, status on the knots),
the scenario that produced it (YAML text, optional) and the versions of drake, numpy,
proxsuite and cofc-drake, in one compressed ``.npz`` (no pickles). `compare_with_golden`
checks a new run against it signal by signal with absolute and relative tolerances,
over an optional time window, and returns a `Comparison` whose `report` says where the
runs part: the first time, the signal and element, the largest error and where it is.
`plot_comparison` draws the two runs and their difference.

The pytest plugin (`cofc_drake.pytest_plugin`, registered by ``pip install``) wraps this
as the ``golden`` fixture with ``--update-goldens``.

Invariant checks (`check_invariants`) are assertions over one run that need no golden:
inputs finite and inside their bounds, at most k fallbacks or deadline misses, a
terminal error at most e, a cost within a factor of the plan's, no safety-limit trip
before a time.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import io
import json
import pathlib
import warnings

import numpy as np

from cofc_drake.experiment import RunLog
from cofc_drake.files import save_figure, write_bytes_atomically

SIGNALS = ("x", "u", "status")
"""The signals a golden holds and a comparison checks (``status`` only its non-timing
columns: qp_status, fallback, deadline_misses, budget_overruns)."""

_STATUS_COMPARED = (0, 1, 3, 5)  # qp_status, fallback, deadline_misses, budget_overruns

DEFAULT_TOLERANCES = {"x": (1e-6, 1e-6), "u": (1e-6, 1e-6), "status": (0.0, 0.0)}
"""(absolute, relative) per signal. The closed loops integrate with an error-controlled
RK5 at accuracy 1e-9 per step (`simulator_config_for`); 1e-6 leaves room for the
accumulation over a run and for another machine's libm, not for a change of the law."""


class VersionMismatchWarning(UserWarning):
    """A golden was recorded with other versions of drake, numpy, proxsuite or cofc-drake."""


def versions() -> dict[str, str]:
    """The versions a golden records."""
    out = {}
    for name in ("drake", "numpy", "proxsuite", "cofc-drake"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _signal(log: RunLog, name: str) -> np.ndarray:
    values = np.asarray(getattr(log, name), dtype=float)
    return values[:, list(_STATUS_COMPARED)] if name == "status" else values


def _kept_samples(num_samples: int, every: int) -> np.ndarray:
    """Every `every`-th sample index, and always the last."""
    kept = np.arange(0, num_samples, every)
    return kept if kept[-1] == num_samples - 1 else np.append(kept, num_samples - 1)


def record_golden(log: RunLog, path, *, scenario_yaml: str | None = None, every: int = 1) -> pathlib.Path:
    """Writes `log` as a golden at `path` (``.npz``), atomically.

    Args:
        scenario_yaml: The scenario that produced the run, kept as text in the golden.
        every: Keep every `every`-th sample (and the last): a long 1 kHz run at
            ``every=10`` takes a tenth of the space; a comparison checks the kept samples
            and so places a divergence to within `every` samples.
    """
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be a positive integer, got every={every!r}")
    if len(log.t) == 0:
        raise ValueError("the run has no samples to record")
    kept = _kept_samples(len(log.t), int(every))
    meta = {"controller": log.controller, "versions": versions(), "scenario": scenario_yaml,
            "every": int(every), "samples": len(log.t)}
    buffer = io.BytesIO()
    np.savez_compressed(buffer, t=np.asarray(log.t, float)[kept],
                        **{name: _signal(log, name)[kept] for name in SIGNALS},
                        meta=np.array(json.dumps(meta)))
    return write_bytes_atomically(pathlib.Path(path), buffer.getvalue())


@dataclasses.dataclass
class Golden:
    """A recorded run: times (K,), the signals by name, and what it was recorded with."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    controller: str
    versions: dict[str, str]
    scenario: str | None
    every: int = 1
    samples: int | None = None  # of the recorded run (None: as many as kept)


def load_golden(path) -> Golden:
    """Reads a golden; ValueError names the file when it is not one."""
    path = pathlib.Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            t = np.array(data["t"])
            return Golden(t, {name: np.array(data[name]) for name in SIGNALS}, meta["controller"],
                          meta["versions"], meta.get("scenario"), int(meta.get("every", 1)),
                          int(meta.get("samples", len(t))))
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(f"{path} is not a cofc-drake golden run: {error}") from error


@dataclasses.dataclass
class Divergence:
    """Where a signal leaves its tolerance: first at `first_time` (element `element`), the
    largest error `largest` at `largest_time` (element `largest_element`)."""

    signal: str
    element: int
    first_time: float
    largest: float
    largest_time: float
    largest_element: int


@dataclasses.dataclass
class Comparison:
    """The outcome of `compare_with_golden`."""

    divergences: list[Divergence]
    version_changes: dict[str, tuple[str, str]]
    window: tuple[float, float]

    @property
    def passed(self) -> bool:
        return not self.divergences

    @property
    def first(self) -> Divergence | None:
        """The divergence that starts first."""
        return min(self.divergences, key=lambda d: d.first_time) if self.divergences else None

    def report(self) -> str:
        """A readable account: where the runs part, per signal."""
        if self.passed:
            return f"the run matches its golden on [{self.window[0]:g}, {self.window[1]:g}] s"
        first = self.first
        lines = [f"the run leaves its golden first at t = {first.first_time:.6g} s, in "
                 f"{first.signal}[{first.element}]"]
        for d in sorted(self.divergences, key=lambda d: d.first_time):
            lines.append(f"  {d.signal}: first at t = {d.first_time:.6g} s (element {d.element}); "
                         f"largest error {d.largest:.3g} at t = {d.largest_time:.6g} s "
                         f"(element {d.largest_element})")
        if self.version_changes:
            changed = ", ".join(f"{k} {a} -> {b}" for k, a, b in
                                ((k, *v) for k, v in self.version_changes.items()))
            lines.append(f"  the golden was recorded with other versions: {changed}")
        return "\n".join(lines)


def compare_with_golden(log: RunLog, golden, *, tolerances: dict | None = None,
                        window: tuple[float, float] | None = None) -> Comparison:
    """Compares `log` with `golden` (a `Golden` or a path) on the golden's samples (all of
    the run's, or every n-th of a golden recorded with ``every=n``).

    Args:
        tolerances: (absolute, relative) per signal name; missing names keep
            `DEFAULT_TOLERANCES`. A sample fails where |new - golden| > abs + rel |golden|.
        window: Only samples with start <= t <= stop (default: the whole run).

    Warns:
        VersionMismatchWarning: when the golden was recorded with other versions.

    Raises:
        ValueError: when the runs' sample times differ (another time step or length).
    """
    golden = load_golden(golden) if not isinstance(golden, Golden) else golden
    tolerances = {**DEFAULT_TOLERANCES, **(tolerances or {})}
    t_run = np.asarray(log.t, dtype=float)
    samples = golden.samples if golden.samples is not None else len(golden.t)
    kept = _kept_samples(len(t_run), golden.every) if len(t_run) else np.zeros(0, int)
    if (len(t_run) != samples or len(kept) != len(golden.t)
            or not np.allclose(t_run[kept], golden.t, rtol=0, atol=1e-9)):
        span = f"[{t_run[0]:g}, {t_run[-1]:g}]" if len(t_run) else "[]"
        raise ValueError(f"the run has {len(t_run)} samples on {span} s, the golden's run {samples} on "
                         f"[{golden.t[0]:g}, {golden.t[-1]:g}] s: not the same run")
    t = golden.t
    start, stop = window if window is not None else (float(t[0]), float(t[-1]))
    inside = (t >= start) & (t <= stop)
    divergences = []
    for name in SIGNALS:
        new, old = _signal(log, name)[kept], golden.signals[name]
        if new.shape != old.shape:
            raise ValueError(f"{name} has shape {new.shape} in the run and {old.shape} in the golden")
        absolute, relative = tolerances[name]
        error = np.abs(new - old)
        bad = (error > absolute + relative * np.abs(old)) | (np.isnan(new) != np.isnan(old))
        bad &= inside[:, None]
        if not bad.any():
            continue
        k, element = np.argwhere(bad)[0]
        masked = np.where(inside[:, None], np.nan_to_num(error, nan=np.inf), 0.0)
        kl, el = np.unravel_index(int(np.argmax(masked)), masked.shape)
        divergences.append(Divergence(name, int(element), float(t[k]), float(masked[kl, el]),
                                      float(t[kl]), int(el)))
    now = versions()
    changes = {k: (golden.versions.get(k, "unknown"), v) for k, v in now.items()
               if golden.versions.get(k) != v}
    if changes:
        warnings.warn("the golden was recorded with other versions: " + ", ".join(
            f"{k} {a} -> {b}" for k, (a, b) in changes.items()), VersionMismatchWarning, stacklevel=2)
    return Comparison(divergences, changes, (start, stop))


def plot_comparison(log: RunLog, golden, path, comparison: Comparison | None = None) -> pathlib.Path:
    """The run against its golden, state and input, with the first divergence marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    golden = load_golden(golden) if not isinstance(golden, Golden) else golden
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, name in zip(axes, ("x", "u"), strict=True):
        ax.plot(golden.t, golden.signals[name], color="0.6", lw=2.5, label="golden")
        ax.plot(log.t, _signal(log, name), lw=1.0, ls="--", label="this run")
        ax.set_ylabel(name)
        if comparison is not None and comparison.first is not None:
            ax.axvline(comparison.first.first_time, color="tab:red", lw=1)
    axes[0].set_title("run (dashed) against its golden (grey); red: where they part first")
    axes[-1].set_xlabel("t [s]")
    path = save_figure(fig, path)
    plt.close(fig)
    return path


def check_invariants(log: RunLog, *, u_min=None, u_max=None, max_fallbacks: int | None = None,
                     max_deadline_misses: int | None = None, terminal_target=None,
                     max_terminal_error: float | None = None, problem=None, plan_cost: float | None = None,
                     max_cost_factor: float | None = None, x_min=None, x_max=None,
                     limits_until: float | None = None) -> list[str]:
    """The invariants of one run that fail, each as a sentence (an empty list: all hold).

    Inputs are always checked finite; the bounds, the counts, the terminal error
    (max |x_end - terminal_target| over the target's entries that are not NaN), the
    cost (`RunLog.cost` of `problem` against `plan_cost` times `max_cost_factor`) and
    the safety limits when given. The limits
    are [x_min, x_max] on the state (use -inf/inf for a free entry, e.g. a velocity limit
    v_max as x_min = -v_max, x_max = v_max); they must hold at every sample with
    t < `limits_until` (default: the whole run); a non-finite state trips them.
    """
    if max_terminal_error is not None and terminal_target is None:
        raise ValueError("max_terminal_error needs terminal_target (the state the run should end at)")
    if max_cost_factor is not None and (problem is None or plan_cost is None):
        raise ValueError(f"max_cost_factor={max_cost_factor!r} needs problem and plan_cost")
    if (u_min is None) != (u_max is None):
        raise ValueError("give both u_min and u_max, or neither")
    if (x_min is None) != (x_max is None):
        raise ValueError("give both x_min and x_max, or neither")
    if limits_until is not None and x_min is None:
        raise ValueError(f"limits_until={limits_until!r} needs x_min and x_max (the safety limits)")
    failures = []
    if not np.isfinite(log.u).all():
        first = np.flatnonzero(~np.isfinite(log.u).all(axis=1))[0]
        failures.append(f"non-finite inputs at t = {log.t[first]:g} s")
    if u_min is not None and u_max is not None:
        outside = log.bound_violations(u_min, u_max)
        if outside:
            failures.append(f"{outside} samples with inputs outside their bounds")
    if max_fallbacks is not None and log.fallbacks > max_fallbacks:
        failures.append(f"{log.fallbacks} fallbacks, more than {max_fallbacks}")
    misses = int(log.fields.deadline_misses[-1]) if len(log.status) else 0
    if max_deadline_misses is not None and misses > max_deadline_misses:
        failures.append(f"{misses} deadline misses, more than {max_deadline_misses}")
    if max_terminal_error is not None:
        end = log.final_state if log.final_state is not None else log.x[-1]
        target = np.asarray(terminal_target, dtype=float)
        checked = ~np.isnan(target)  # NaN: an entry the target leaves free
        if not checked.any():
            raise ValueError("terminal_target has no entry to check (all NaN)")
        error = float(np.max(np.abs(np.asarray(end, dtype=float) - target)[checked], initial=0.0))
        error = error if np.all(np.isfinite(np.asarray(end)[checked])) else np.inf
        if error > max_terminal_error:
            failures.append(f"terminal error {error:.3g}, more than {max_terminal_error:g}")
    if x_min is not None:
        failures += _limit_trips(log, x_min, x_max, limits_until)
    if max_cost_factor is not None:
        cost = log.cost(problem)
        if cost > max_cost_factor * plan_cost:
            failures.append(f"cost {cost:.6g}, more than {max_cost_factor:g} x the plan's {plan_cost:.6g}")
    return failures


def _limit_trips(log: RunLog, x_min, x_max, until: float | None) -> list[str]:
    x = np.asarray(log.x, dtype=float)
    lower = np.broadcast_to(np.asarray(x_min, dtype=float), x.shape[1:])
    upper = np.broadcast_to(np.asarray(x_max, dtype=float), x.shape[1:])
    if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(lower > upper):
        raise ValueError(f"x_min={lower.tolist()} and x_max={upper.tolist()} are not limits (NaN, or "
                         "x_min above x_max)")
    checked = np.asarray(log.t) < until if until is not None else np.ones(len(x), dtype=bool)
    tripped = ~((x >= lower) & (x <= upper)) & checked[:, None]
    if not tripped.any():
        return []
    k, i = np.argwhere(tripped)[0]
    samples = int(np.count_nonzero(tripped.any(axis=1)))
    return [f"safety limit tripped first at t = {log.t[k]:g} s: x[{i}] = {x[k, i]:.6g} outside "
            f"[{lower[i]:g}, {upper[i]:g}] ({samples} samples tripped"
            + (f" before t = {until:g} s)" if until is not None else ")")]
