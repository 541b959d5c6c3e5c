"""What a compiled module defines for its plant; stubs here, so that the loops of
`cofc_drake.kernels.loops` and `cofc_drake.kernels.integrators` are plain Python files.

`cofc_drake.kernels.compiler` writes, per plant, a module with these functions
(``field`` from the plant's expressions or its own source, ``step`` one of the
integrators, ``field_jacobian`` where the plant gives its Jacobian, and ``states`` and
``inputs``, its sizes) followed by the loops, whose import of this module it leaves out.
Called directly, a stub says so; the sizes' stubs return the size they are given.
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


def states(count):
    """The plant's number of states n, given an array's (a compiled module's is a constant of
    the module, so that its loops are compiled for that size; an array of another size is
    refused)."""
    return count


def inputs(count):
    """The plant's number of inputs m (as `states`)."""
    return count
