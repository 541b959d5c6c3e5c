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
    def of_expressions(cls, f_texts: list[str]) -> FieldSource:
        """f's expressions in X[i], U[j], T (`SymbolicVectorField.f_texts`)."""
        return cls("\n".join(f"    out[{i}] = {text}" for i, text in enumerate(f_texts)), len(f_texts))
