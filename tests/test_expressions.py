"""Common subexpressions of a plant's expressions (`cofc_drake.kernels.expressions`)."""

import math

import numpy as np
import pytest

from cofc_drake.kernels.expressions import common_subexpressions
from cofc_drake.plants.multi_input import make_two_link_arm_problem

NAMESPACE = {name: getattr(math, name) for name in ("sin", "cos", "sqrt", "exp", "atan2", "tanh")}
NAMESPACE.update(pow=pow, abs=abs, min=min, max=max,
                 if_then_else=lambda condition, a, b: a if condition else b)


def evaluator(assignments, expressions):
    """The rewritten expressions as one Python function of X, U, T."""
    lines = [f"    {name} = {text}\n" for name, text in assignments]
    source = "def g(X, U, T):\n" + "".join(lines) + f"    return [{', '.join(expressions)}]\n"
    scope = dict(NAMESPACE)
    exec(source, scope)  # noqa: S102
    return scope["g"]


def test_a_repeated_term_is_computed_once():
    texts = ["sin(X[0]) * sin(X[0]) + U[0]", "(sin(X[0]) + 1.0)", "X[1]", "pow(X[1], 2)"]
    assignments, expressions = common_subexpressions(texts)
    assert assignments == [("_s0", "sin(X[0])")]
    assert expressions == ["_s0 * _s0 + U[0]", "_s0 + 1.0", "X[1]", "pow(X[1], 2)"]


def test_the_two_link_arms_f_and_jacobian_compute_bit_for_bit_what_their_texts_do():
    field = make_two_link_arm_problem().dynamics._field
    texts = field.f_texts + field.jacobian_texts
    assignments, expressions = common_subexpressions(texts)
    original = evaluator([], texts)
    rewritten = evaluator(assignments, expressions)
    assert sum(len(t) for _, t in assignments) + sum(map(len, expressions)) < 0.5 * sum(map(len, texts))
    rng = np.random.default_rng(3)
    for _ in range(100):
        x, u = rng.normal(0, 3, 4).tolist(), rng.normal(0, 10, 2).tolist()
        assert rewritten(x, u, 0.2) == original(x, u, 0.2)  # exactly: the same operations


def test_an_integer_and_a_float_constant_stay_apart():
    assignments, expressions = common_subexpressions(["X[0] / 2 + X[0] / 2.0", "X[0] / 2 * 3"])
    assert ("_s0", "X[0] / 2") in assignments and "X[0] / 2.0" in expressions[0]


@pytest.mark.parametrize(("texts", "match"), [(["X[0] +"], r"not a Python expression: 'X\[0\] \+'"),
                                              (["_s1 * 2"], r"'_s1 \* 2' names a temporary")])
def test_bad_texts_are_named(texts, match):
    with pytest.raises(ValueError, match=match):
        common_subexpressions(texts)
