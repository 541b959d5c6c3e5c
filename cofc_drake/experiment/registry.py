"""The case registry: what ``cofc-drake`` offers a job for.

A case joins it in one of two ways:

- an entry point in the group ``cofc_drake.cases`` of any installed distribution,
  naming the `Case` subclass (the project's own cases are registered so), e.g. in a
  user's ``pyproject.toml``::

      [project.entry-points."cofc_drake.cases"]
      my_arm = "my_package.my_arm:MyArmCase"

- `register_case` at run time (a script or a notebook), also usable as a decorator.

`cases()` loads the entry points once; a broken one is reported by a warning naming
it, and the other cases stay available.
"""

from __future__ import annotations

import importlib.metadata
import warnings

from cofc_drake.experiment.case import Case

ENTRY_POINT_GROUP = "cofc_drake.cases"
"""The entry-point group that registers a case."""

_registered: dict[str, type[Case]] = {}
_loaded_entry_points = False


def register_case(case: type[Case], *, replace: bool = False) -> type[Case]:
    """Adds the `Case` subclass `case` under its ``name`` and returns it (so it works as a
    class decorator).

    Raises:
        TypeError: if `case` is not a complete `Case` subclass (`Case.check`).
        ValueError: if another class holds the name and `replace` is not set.
    """
    if not (isinstance(case, type) and issubclass(case, Case)):
        raise TypeError(f"register_case takes a Case subclass, got {case!r}")
    case.check()
    held = _registered.get(case.name)
    if held is not None and held is not case and not replace:
        raise ValueError(f"a case named {case.name!r} is registered already ({held.__module__}."
                         f"{held.__qualname__}); pass replace=True to replace it")
    _registered[case.name] = case
    return case


def unregister_case(name: str) -> None:
    """Removes the case `name` (KeyError naming it when there is none)."""
    cases()
    if name not in _registered:
        raise KeyError(f"no case named {name!r}; registered: {sorted(_registered)}")
    del _registered[name]


def _load_entry_points() -> None:
    global _loaded_entry_points
    if _loaded_entry_points:
        return
    _loaded_entry_points = True
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):  # in their files' order
        try:
            case = entry.load()
            if getattr(case, "name", None) != entry.name:
                raise TypeError("the entry point's name must be the case's name "
                                f"{getattr(case, 'name', None)!r}")
            if entry.name not in _registered:
                register_case(case)
        except Exception as error:  # a user's broken package must not take the others down
            warnings.warn(f"the case entry point {entry.name} = {entry.value!r} ({ENTRY_POINT_GROUP}) "
                          f"does not load: {type(error).__name__}: {error}", stacklevel=3)


def cases() -> dict[str, type[Case]]:
    """Every registered case class by name: the entry points' (in the order their
    distributions declare them), then `register_case`'s."""
    _load_entry_points()
    return dict(_registered)


def case_named(name: str) -> Case:
    """An instance of the registered case `name`.

    Raises:
        ValueError: naming the registered cases when there is none of that name.
    """
    known = cases()
    if name not in known:
        raise ValueError(f"case must be one of {sorted(known)}, got {name!r}")
    return known[name]()
