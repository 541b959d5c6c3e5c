"""What a compiled module defines for its plant; stubs here, so that the loops of
`cofc_drake.kernels.loops` and `cofc_drake.kernels.integrators` are plain Python files.

`cofc_drake.kernels.compiler` writes, per plant, a module with these three functions
(``field`` from the plant's expressions or its own source, ``step`` one of the
integrators, ``field_jacobian`` where the plant gives its Jacobian) followed by the
loops, whose import of this module it leaves out. Called directly, a stub says so.
"""


def field(X, U, T, out):
    """out = f(X, U, T), the plant's vector field (n,)."""
    raise NotImplementedError("cofc_drake.kernels.plant.field is a stub; a compiled module defines "
                              "the plant's")


def step(x, u, t, h, out):
    """out = the discrete map from x over [t, t + h] with u held."""
    raise NotImplementedError("cofc_drake.kernels.plant.step is a stub; a compiled module defines "
                              "the plant's")


def field_jacobian(X, U, T, out, jac):
    """out = f(X, U, T) and jac = [f_x, f_u] (n, n + m)."""
    raise NotImplementedError("cofc_drake.kernels.plant.field_jacobian is a stub; a compiled module defines "
                              "the plant's")
