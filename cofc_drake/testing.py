"""Simulator-based regression tests: golden closed-loop runs and invariant checks.

A golden is one recorded run (`RunLog`: times, states, inputs, status on the knots),
the scenario that produced it (YAML text, optional) and the versions of drake, numpy,
proxsuite and cofc-drake, in one compressed ``.npz`` (no pickles). `compare_with_golden`
checks a new run against it signal by signal with absolute and relative tolerances,
over an optional time window, and returns a `Comparison` whose `report` says where the
runs part, per signal: the first time, the element (by name where the run has names),
the golden's and the new value there, the tolerance and by how much the error exceeds
it, and the largest error. `plot_comparison` draws both runs and, per signal, the error
against its tolerance.

`simulate_closed_loop` (from `cofc_drake.experiment`) runs a controller on a Drake plant
in one call and returns the `RunLog` to guard. The pytest plugin
(`cofc_drake.pytest_plugin`, registered by ``pip install``) wraps the comparison as the
``golden`` fixture with ``--update-goldens``.

Invariant checks (`check_invariants`) are assertions over one run that need no golden:
inputs finite and inside their bounds, at most k fallbacks or deadline misses, a
terminal error at most e, a cost within a factor of the plan's, no safety-limit trip
before a time. Each failure names the first time, the element, the value and the bound.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import io
import json
import pathlib
import warnings

import matplotlib.pyplot as plt
import numpy as np

from cofc_drake.controllers import STATUS_FIELDS
from cofc_drake.experiment import RunLog, simulate_closed_loop
from cofc_drake.files import save_figure, write_bytes_atomically
from cofc_drake.qp.box_qp import QPStatus

__all__ = ["SIGNALS", "DEFAULT_TOLERANCES", "VersionMismatchWarning", "Golden", "Divergence", "Comparison",
           "versions", "record_golden", "load_golden", "compare_with_golden", "plot_comparison",
           "comparison_figure", "check_invariants", "simulate_closed_loop", "element_label"]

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


_STATUS_NAMES = tuple(STATUS_FIELDS[i] for i in _STATUS_COMPARED)


def element_label(signal: str, index: int, names: dict | None = None) -> str:
    """How reports name entry `index` of `signal`: ``x[1] (theta_dot)`` where `names` (per
    signal) has a name for it, ``status.fallback`` for a status column, else ``x[1]``."""
    if signal == "status":
        return f"status.{_STATUS_NAMES[index]}"
    known = (names or {}).get(signal)
    return f"{signal}[{index}] ({known[index]})" if known and index < len(known) else f"{signal}[{index}]"


def _log_names(log: RunLog) -> dict:
    return {key: list(value) for key, value in (getattr(log, "names", None) or {}).items()}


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
            "every": int(every), "samples": len(log.t), "names": _log_names(log)}
    buffer = io.BytesIO()
    np.savez_compressed(buffer, t=np.asarray(log.t, float)[kept],
                        **{name: _signal(log, name)[kept] for name in SIGNALS},
                        meta=np.array(json.dumps(meta)))
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes_atomically(path, buffer.getvalue())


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
    names: dict = dataclasses.field(default_factory=dict)  # element names of x and u, if recorded


def load_golden(path) -> Golden:
    """Reads a golden; ValueError names the file when it is not one."""
    path = pathlib.Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            t = np.array(data["t"])
            return Golden(t, {name: np.array(data[name]) for name in SIGNALS}, meta["controller"],
                          meta["versions"], meta.get("scenario"), int(meta.get("every", 1)),
                          int(meta.get("samples", len(t))), dict(meta.get("names") or {}))
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(f"{path} is not a cofc-drake golden run: {error}") from error


@dataclasses.dataclass
class Divergence:
    """Where a signal leaves its tolerance.

    Attributes:
        signal: "x", "u" or "status".
        element: The entry that leaves first; `label` names it.
        first_time: When [s].
        largest: The largest error |new - golden| in the window, at `largest_time` in
            entry `largest_element`.
        golden_value, new_value: The two runs' values at the first divergence.
        absolute, relative: The signal's tolerance: a sample fails where
            |new - golden| > absolute + relative |golden|.
        allowed: That bound at the first divergence.
        label, largest_label: How the report names the two entries (`element_label`).
    """

    signal: str
    element: int
    first_time: float
    largest: float
    largest_time: float
    largest_element: int
    golden_value: float = np.nan
    new_value: float = np.nan
    absolute: float = 0.0
    relative: float = 0.0
    allowed: float = 0.0
    label: str = ""
    largest_label: str = ""

    @property
    def error(self) -> float:
        """|new - golden| at the first divergence (inf where one of them is NaN)."""
        error = abs(self.new_value - self.golden_value)
        return error if np.isfinite(error) else np.inf

    @property
    def exceeded(self) -> float:
        """The error at the first divergence over its allowed bound (inf for a zero tolerance)."""
        return self.error / self.allowed if self.allowed > 0 else np.inf


def _times(value: float) -> str:
    return "any difference (zero tolerance)" if not np.isfinite(value) else f"{value:.3g} x the tolerance"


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
        lines = [f"the run leaves its golden first at t = {first.first_time:.6g} s, in {first.label}"]
        for d in sorted(self.divergences, key=lambda d: d.first_time):
            lines.append(
                f"  {d.signal} (tolerance {d.absolute:g} + {d.relative:g} |golden|): first at "
                f"t = {d.first_time:.6g} s in {d.label}: golden {d.golden_value:.10g}, this run "
                f"{d.new_value:.10g}, error {d.error:.3g} against {d.allowed:.3g} allowed "
                f"({_times(d.exceeded)}); largest error {d.largest:.3g} at t = {d.largest_time:.6g} s "
                f"in {d.largest_label}")
        if self.version_changes:
            changed = ", ".join(f"{k} {a} -> {b}" for k, a, b in
                                ((k, *v) for k, v in self.version_changes.items()))
            lines.append(f"  the golden was recorded with other versions: {changed}")
        return "\n".join(lines)


def _tolerances(tolerances: dict | None) -> dict:
    tolerances = {**DEFAULT_TOLERANCES, **(tolerances or {})}
    for name, pair in tolerances.items():
        if name not in SIGNALS:
            raise ValueError(f"tolerances has {name!r}; the signals are {SIGNALS}")
        try:
            absolute, relative = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise ValueError(f"tolerances[{name!r}] must be (absolute, relative), got {pair!r}") from None
        if not (absolute >= 0 and relative >= 0 and np.isfinite(absolute) and np.isfinite(relative)):
            raise ValueError(f"tolerances[{name!r}] must be finite and >= 0, got {pair!r}")
        tolerances[name] = (absolute, relative)
    return tolerances


def _matched_samples(log: RunLog, golden: Golden) -> np.ndarray:
    """The run's sample indices that the golden kept; ValueError when they are not the same run."""
    t_run = np.asarray(log.t, dtype=float)
    samples = golden.samples if golden.samples is not None else len(golden.t)
    kept = _kept_samples(len(t_run), golden.every) if len(t_run) else np.zeros(0, int)
    if (len(t_run) != samples or len(kept) != len(golden.t)
            or not np.allclose(t_run[kept], golden.t, rtol=0, atol=1e-9)):
        span = f"[{t_run[0]:g}, {t_run[-1]:g}]" if len(t_run) else "[]"
        raise ValueError(f"the run has {len(t_run)} samples on {span} s, the golden's run {samples} on "
                         f"[{golden.t[0]:g}, {golden.t[-1]:g}] s: not the same run")
    return kept


def compare_with_golden(log: RunLog, golden, *, tolerances: dict | None = None,
                        window: tuple[float, float] | None = None, stacklevel: int = 1) -> Comparison:
    """Compares `log` with `golden` (a `Golden` or a path) on the golden's samples (all of
    the run's, or every n-th of a golden recorded with ``every=n``).

    Args:
        tolerances: (absolute, relative) per signal name; missing names keep
            `DEFAULT_TOLERANCES`. A sample fails where |new - golden| > abs + rel |golden|.
        window: Only samples with start <= t <= stop (default: the whole run).
        stacklevel: Where a `VersionMismatchWarning` points, counted from the caller
            (1: the call of this function; a helper that wraps it passes 2).

    Warns:
        VersionMismatchWarning: when the golden was recorded with other versions.

    Raises:
        ValueError: when the runs' sample times differ (another time step or length).
    """
    golden = load_golden(golden) if not isinstance(golden, Golden) else golden
    tolerances = _tolerances(tolerances)
    kept = _matched_samples(log, golden)
    names = {**golden.names, **_log_names(log)}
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
        allowed = absolute + relative * np.abs(old)
        bad = (error > allowed) | (np.isnan(new) != np.isnan(old))
        bad &= inside[:, None]
        if not bad.any():
            continue
        k, element = np.argwhere(bad)[0]
        masked = np.where(inside[:, None], np.nan_to_num(error, nan=np.inf), 0.0)
        kl, el = np.unravel_index(int(np.argmax(masked)), masked.shape)
        divergences.append(Divergence(
            name, int(element), float(t[k]), float(masked[kl, el]), float(t[kl]), int(el),
            golden_value=float(old[k, element]), new_value=float(new[k, element]), absolute=absolute,
            relative=relative, allowed=float(allowed[k, element]),
            label=element_label(name, int(element), names),
            largest_label=element_label(name, int(el), names)))
    now = versions()
    changes = {k: (golden.versions.get(k, "unknown"), v) for k, v in now.items()
               if golden.versions.get(k) != v}
    if changes:
        warnings.warn("the golden was recorded with other versions: " + ", ".join(
            f"{k} {a} -> {b}" for k, (a, b) in changes.items()), VersionMismatchWarning,
            stacklevel=stacklevel + 1)
    return Comparison(divergences, changes, (start, stop))


ERROR_FLOOR = 1e-6
"""The bottom of the comparison plot's error axis, in units of the tolerance: smaller
errors (exact agreement included) are drawn on it."""


def plot_comparison(log: RunLog, golden, path, comparison: Comparison | None = None, *,
                    tolerances: dict | None = None) -> pathlib.Path:
    """Writes `comparison_figure` as a PNG at `path` (its folders are created); returns the path."""
    fig = comparison_figure(log, golden, comparison, tolerances=tolerances)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path = save_figure(fig, path)
    plt.close(fig)
    return path


def comparison_figure(log: RunLog, golden, comparison: Comparison | None = None, *,
                      tolerances: dict | None = None):
    """The run against its golden, as a matplotlib figure: per signal x and u, a panel of
    both runs (the golden wide and pale beneath, the run thin on top, elements by name)
    and a panel of the error over its tolerance against time, on a log scale with the
    tolerance (1) as a dashed line; the status's error too where it differs. The first
    divergence is marked in red.

    Args:
        comparison: The `compare_with_golden` result to mark (default: none marked).
        tolerances: As for `compare_with_golden` (default `DEFAULT_TOLERANCES`).
    """
    golden = load_golden(golden) if not isinstance(golden, Golden) else golden
    tolerances = _tolerances(tolerances)
    kept = _matched_samples(log, golden)
    names = {**golden.names, **_log_names(log)}
    status_differs = not np.array_equal(_signal(log, "status")[kept], golden.signals["status"])
    shown = ("x", "u", "status") if status_differs else ("x", "u")
    rows = 2 * len(shown) - (1 if status_differs else 0)
    fig, axes = plt.subplots(rows, 1, figsize=(10, 2.3 * rows + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    row = 0
    first = comparison.first if comparison is not None else None
    for name in shown:
        old, new = golden.signals[name], _signal(log, name)[kept]
        labels = [element_label(name, i, names) for i in range(old.shape[1])]
        colours = [f"C{i % 10}" for i in range(old.shape[1])]
        if name != "status":
            ax = axes[row]
            row += 1
            for i in range(old.shape[1]):
                ax.plot(golden.t, old[:, i], color=colours[i], lw=4.0, alpha=0.25)
                ax.plot(golden.t, new[:, i], color=colours[i], lw=1.0, label=labels[i])
            ax.set_ylabel(name)
            ax.legend(loc="upper left", fontsize=7, ncol=min(old.shape[1], 6), framealpha=0.8)
        ax = axes[row]
        row += 1
        absolute, relative = tolerances[name]
        allowed = absolute + relative * np.abs(old)
        error = np.nan_to_num(np.abs(new - old), nan=np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(error == 0.0, 0.0, error / allowed)
        ratio = np.clip(np.nan_to_num(ratio, posinf=1e12), ERROR_FLOOR, 1e12)
        for i in range(old.shape[1]):
            ax.semilogy(golden.t, ratio[:, i], color=colours[i], lw=1.0,
                        label=labels[i] if name == "status" else None)
        ax.axhline(1.0, color="k", ls="--", lw=1.0, label="tolerance")
        ax.set_ylim(ERROR_FLOOR / 2, max(10.0, float(ratio.max()) * 3))
        ax.set_ylabel(f"|error| / tol\n{name}")
        ax.legend(loc="upper left", fontsize=7, ncol=4, framealpha=0.8)
        ax.text(0.995, 0.04, f"tolerance {absolute:g} + {relative:g} |golden|", transform=ax.transAxes,
                ha="right", fontsize=7)
    if first is not None:
        for ax in axes:
            ax.axvline(first.first_time, color="tab:red", lw=1.0)
    title = ("this run (thin) over its golden (wide, pale)"
             + (f"; red: first divergence, t = {first.first_time:.6g} s in {first.label}" if first else ""))
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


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
    names = _log_names(log)
    u = np.asarray(log.u, dtype=float)
    t = np.asarray(log.t, dtype=float)
    if not np.isfinite(u).all():
        k, j = np.argwhere(~np.isfinite(u))[0]
        count = int(np.count_nonzero(~np.isfinite(u).all(axis=1)))
        failures.append(f"non-finite input first at t = {t[k]:g} s: {element_label('u', int(j), names)} = "
                        f"{u[k, j]} ({count} samples with a non-finite input)")
    if u_min is not None and u_max is not None:
        lower = np.broadcast_to(np.asarray(u_min, dtype=float), u.shape[1:])
        upper = np.broadcast_to(np.asarray(u_max, dtype=float), u.shape[1:])
        tolerance = 1e-12
        outside = np.isfinite(u) & ((u < lower - tolerance) | (u > upper + tolerance))
        if outside.any():
            k, j = np.argwhere(outside)[0]
            excess = np.where(outside, np.maximum(lower - u, u - upper), 0.0)
            kl, jl = np.unravel_index(int(np.argmax(excess)), excess.shape)
            failures.append(
                f"input outside its bounds first at t = {t[k]:g} s: {element_label('u', int(j), names)} = "
                f"{u[k, j]:.10g} outside [{lower[j]:g}, {upper[j]:g}] ({log.bound_violations(u_min, u_max)} "
                f"samples outside; the largest excess {excess[kl, jl]:.3g} at t = {t[kl]:g} s in "
                f"{element_label('u', int(jl), names)})")
    fields = log.fields if len(log.status) else None
    if max_fallbacks is not None and log.fallbacks > max_fallbacks:
        k = int(np.flatnonzero(fields.fallback > 0)[0])
        code = int(fields.qp_status[k])
        reason = QPStatus(code).name if code in QPStatus._value2member_map_ else str(code)
        failures.append(f"{log.fallbacks} fallbacks, more than {max_fallbacks}: the first at t = {t[k]:g} s "
                        f"(qp_status {reason})")
    misses = int(fields.deadline_misses[-1]) if fields is not None else 0
    if max_deadline_misses is not None and misses > max_deadline_misses:
        k = int(np.flatnonzero(fields.deadline_misses > 0)[0])
        failures.append(f"{misses} deadline misses, more than {max_deadline_misses}: the first by "
                        f"t = {t[k]:g} s")
    if max_terminal_error is not None:
        end = np.asarray(log.final_state if log.final_state is not None else log.x[-1], dtype=float)
        target = np.asarray(terminal_target, dtype=float)
        checked = ~np.isnan(target)  # NaN: an entry the target leaves free
        if not checked.any():
            raise ValueError("terminal_target has no entry to check (all NaN)")
        gap = np.where(checked, np.nan_to_num(np.abs(end - target), nan=np.inf), -1.0)
        i = int(np.argmax(gap))
        if gap[i] > max_terminal_error:
            failures.append(f"terminal error {gap[i]:.3g}, more than {max_terminal_error:g}: "
                            f"{element_label('x', i, names)} ends at {end[i]:.10g}, "
                            f"the target is {target[i]:g}")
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
    label = element_label("x", int(i), _log_names(log))
    return [f"safety limit tripped first at t = {log.t[k]:g} s: {label} = {x[k, i]:.6g} outside "
            f"[{lower[i]:g}, {upper[i]:g}] ({samples} samples tripped"
            + (f" before t = {until:g} s)" if until is not None else ")")]
