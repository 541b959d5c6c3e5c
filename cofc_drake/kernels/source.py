"""A plant's vector field as source for the compiled kernels."""

from __future__ import annotations

import dataclasses

from cofc_drake.kernels.expressions import common_subexpressions

MAX_JACOBIAN_CHARS = 40_000
"""The longest ``field_jacobian`` body (characters, after `common_subexpressions`) a
symbolic field is compiled with; a longer Jacobian stays numpy's. numba compiles about
1 ms per character on the project's VM, once per plant and machine."""


@dataclasses.dataclass(frozen=True)
class FieldSource:
    """f as Python source for numba: `body` fills ``out`` (n,) from ``X`` (n,), ``U`` (m,),
    ``T`` in ``field(X, U, T, out)``; `preamble` holds what it needs at module level;
    `extra` more kernels: ``field_jacobian(X, U, T, out, jac)`` enables the loops that
    need f's Jacobian (``steps_and_jacobians``, ``sweep_iteration``)."""

    body: str
    num_states: int
    preamble: str = ""
    extra: str = ""

    @classmethod
    def of_expressions(cls, f_texts: list[str], jacobian_texts: list[str] | None = None) -> FieldSource:
        """f's expressions in X[i], U[j], T (`SymbolicVectorField.f_texts`), and optionally
        those of its Jacobian [f_x, f_u], row by row (`SymbolicVectorField.jacobian_texts`),
        which become ``field_jacobian`` unless, with their common subexpressions written
        once, they are longer than `MAX_JACOBIAN_CHARS`.

        Raises:
            ValueError: for a text that is not one Python expression, or `jacobian_texts`
                that are not n (n + m) expressions (m >= 1).
        """
        n = len(f_texts)
        field = _assignments(*common_subexpressions(f_texts), [f"out[{i}]" for i in range(n)])
        if jacobian_texts is None:
            return cls(field, n)
        if n == 0 or len(jacobian_texts) % n or len(jacobian_texts) <= n * n:
            raise ValueError(f"jacobian_texts must hold n (n + m) expressions for n = {n} states and "
                             f"m >= 1 inputs, got {len(jacobian_texts)}")
        width = len(jacobian_texts) // n
        temporaries, values = common_subexpressions(list(f_texts) + list(jacobian_texts))
        targets = [f"out[{i}]" for i in range(n)] + [f"jac[{i // width}, {i % width}]"
                                                     for i in range(len(jacobian_texts))]
        body = _assignments(temporaries, values, targets)
        if len(body) > MAX_JACOBIAN_CHARS:
            return cls(field, n)
        extra = f"\n\n@njit(cache=True, nogil=True)\ndef field_jacobian(X, U, T, out, jac):\n{body}\n"
        return cls(field, n, extra=extra)


def _assignments(temporaries: list[tuple[str, str]], values: list[str], targets: list[str]) -> str:
    """A function body: the temporaries, then each target assigned its value."""
    lines = [f"    {name} = {text}" for name, text in temporaries]
    lines += [f"    {target} = {value}" for target, value in zip(targets, values, strict=True)]
    return "\n".join(lines)
