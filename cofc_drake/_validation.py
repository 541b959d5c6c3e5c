"""Argument checks whose error messages name the offending value."""

from __future__ import annotations

import dataclasses
import os
import typing

import numpy as np


def pool_size(workers: int, tasks: int) -> int:
    """How many worker processes `tasks` tasks get when `workers` are asked for: no more
    than the tasks and than the cores this process may run on (more would only share
    them), and at least one."""
    return max(1, min(int(workers), int(tasks), len(os.sched_getaffinity(0))))


def require_finite(name: str, value) -> None:
    """Raises ValueError naming `name` if `value` has a NaN or infinite entry."""
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        if array.ndim == 0:
            raise ValueError(f"{name} must be finite, got {name}={float(array)!r}")
        index = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        where = ", ".join(map(str, index))
        raise ValueError(
            f"{name} must be finite, got {name}[{where}]={array[index]!r} in {name}={_show(value)}")


def as_vector(name: str, value, size: int | None = None) -> np.ndarray:
    """Returns `value` as a finite 1-D float array, optionally of length `size`."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be numeric, got {name}={value!r}") from error
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a vector, got shape {array.shape}")
    if size is not None and array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {array.shape}")
    require_finite(name, array)
    return array


def as_matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    """Returns `value` as a finite float matrix of the given shape."""
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {array.shape}")
    require_finite(name, array)
    return array


def as_weight_matrix(name: str, value, size: int) -> np.ndarray:
    """A symmetric positive semidefinite weight, given as a matrix or its diagonal."""
    array = np.array(value, dtype=float)
    if array.ndim <= 1:
        array = np.diag(as_vector(name, array, size))
    matrix = as_matrix(name, array, (size, size))
    if not np.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name} must be symmetric, got {name}={_show(value)}")
    smallest = np.linalg.eigvalsh(matrix).min() if size else 0.0
    if smallest < -1e-10 * max(1.0, np.abs(matrix).max()):
        raise ValueError(
            f"{name} must be positive semidefinite (smallest eigenvalue {smallest:g}), "
            f"got {name}={_show(value)}"
        )
    return matrix


def require_positive(name: str, value: float) -> float:
    """`value` as a float; ValueError naming `name` unless it is a positive finite number."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a positive finite number, got {name}={value!r}")
    try:
        value = float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a positive finite number, got {name}={value!r}") from error
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {name}={value!r}")
    return value


def require_count(name: str, value, *, least: int = 0) -> int:
    """`value` as an int; ValueError naming `name` unless it is an integer >= `least`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{name} must be an integer >= {least}, got {name}={value!r}")
    return int(value)


def _show(value) -> str:
    text = np.array2string(np.asarray(value), threshold=12, precision=6).replace("\n", "")
    return text if len(text) < 300 else text[:300] + "..."


def check_field_types(instance) -> None:
    """ValueError naming the first field of a dataclass `instance` whose value is not of
    its annotated type: ``float`` a finite real number (not a bool), ``int`` an integer (not
    a bool), ``bool`` a bool, ``str`` a str, ``list[T]`` a list or tuple of such values, and a
    class an instance of it. Other annotations are not checked."""
    hints = typing.get_type_hints(type(instance))
    for field in dataclasses.fields(instance):
        expected = hints.get(field.name)
        value = getattr(instance, field.name)
        problem = _type_problem(expected, value)
        if problem:
            raise ValueError(f"{type(instance).__name__}.{field.name} must be {problem}, "
                             f"got {field.name}={value!r}")


_BOOLS = (bool, np.bool_)


def _type_problem(expected, value) -> str | None:
    """What `value` should be instead, or None when it fits `expected`."""
    if expected is float:
        real = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, _BOOLS)
        return None if real and np.isfinite(value) else "a finite number"
    if expected is int:
        integral = isinstance(value, (int, np.integer)) and not isinstance(value, _BOOLS)
        return None if integral else "an integer"
    if expected is bool:
        return None if isinstance(value, _BOOLS) else "True or False"
    if expected is str:
        return None if isinstance(value, str) else "a string"
    if typing.get_origin(expected) is list:
        (item,) = typing.get_args(expected) or (None,)
        if not isinstance(value, (list, tuple)):
            return "a list"
        for entry in value:
            problem = _type_problem(item, entry)
            if problem:
                return f"a list of which each entry is {problem} (one is {entry!r})"
        return None
    if isinstance(expected, type) and dataclasses.is_dataclass(expected):
        return None if isinstance(value, expected) else f"a {expected.__name__}"
    if isinstance(expected, type) and expected.__module__.startswith("pydrake"):
        return None if isinstance(value, expected) else f"a {expected.__name__}"
    return None
