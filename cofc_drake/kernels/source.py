"""A plant's vector field as source for the compiled kernels."""

from __future__ import annotations

import dataclasses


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
        which become ``field_jacobian``."""
        n = len(f_texts)
        values = [f"    out[{i}] = {text}" for i, text in enumerate(f_texts)]
        if jacobian_texts is None:
            return cls("\n".join(values), n)
        if n == 0 or len(jacobian_texts) % n or len(jacobian_texts) <= n * n:
            raise ValueError(f"jacobian_texts must hold n (n + m) expressions for n = {n} states and "
                             f"m >= 1 inputs, got {len(jacobian_texts)}")
        width = len(jacobian_texts) // n
        entries = [f"    jac[{i // width}, {i % width}] = {text}" for i, text in enumerate(jacobian_texts)]
        extra = ("\n\n@njit(cache=True, nogil=True)\ndef field_jacobian(X, U, T, out, jac):\n"
                 + "\n".join(values + entries) + "\n")
        return cls("\n".join(values), n, extra=extra)
