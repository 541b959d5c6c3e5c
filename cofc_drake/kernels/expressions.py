"""Common subexpressions of a plant's expressions, for the compiled kernels' source.

Drake's symbolic Jacobian of a plant repeats the same products and trigonometric terms
in many entries (Drake's quadrotor: 105,000 characters for its 192 entries), and numba
compiles about 1 ms per character on the project's VM. `common_subexpressions` writes
each repeated subexpression once, as a temporary, and the entries in terms of them
(the quadrotor's f and Jacobian: 111,000 -> 6,600 characters). Every expression keeps
its own tree of operations, so what it computes is bit for bit what the text computed.
"""

from __future__ import annotations

import ast
import collections

_LEAVES = (ast.Name, ast.Constant, ast.Subscript, ast.expr_context, ast.operator, ast.unaryop, ast.cmpop,
           ast.boolop)
"""Nodes never worth a temporary: names, numbers, X[i], and the operators' own nodes."""


class _Forest:
    """The expressions' trees with equal subtrees stored once, and how often each occurs."""

    def __init__(self):
        self._ids: dict[tuple, int] = {}
        self.nodes: list[tuple[type, tuple]] = []  # per id: the node's type, its fields
        self.occurrences: collections.Counter = collections.Counter()

    def add(self, node: ast.AST) -> int:
        """The id of `node`'s tree (children first), counting one more occurrence of it."""
        fields = []
        for name, value in ast.iter_fields(node):
            if isinstance(value, ast.AST):
                fields.append((name, self.add(value)))
            elif isinstance(value, list):
                fields.append((name, [self.add(v) if isinstance(v, ast.AST) else ("value", v)
                                      for v in value]))
            else:
                fields.append((name, ("value", value)))
        key = (type(node).__name__, repr(fields))
        index = self._ids.get(key)
        if index is None:
            index = self._ids[key] = len(self.nodes)
            self.nodes.append((type(node), tuple(fields)))
        self.occurrences[index] += 1
        return index


def common_subexpressions(texts: list[str], *, prefix: str = "_s") -> tuple[list[tuple[str, str]], list[str]]:
    """Python expressions `texts` as temporaries and the expressions in terms of them.

    Args:
        texts: Python expressions (those of `SymbolicVectorField`: X[i], U[j], T, numbers,
            arithmetic and calls).
        prefix: Of the temporaries' names (``_s0``, ``_s1``, ...); no text may use one.

    Returns:
        (assignments, expressions): ``(name, text)`` per temporary, in an order in which
        each uses only earlier ones, and each of `texts` rewritten to use them.

    Raises:
        ValueError: for a text that is not one Python expression, or one naming a
            temporary.
    """
    forest = _Forest()
    roots = []
    for text in texts:
        try:
            tree = ast.parse(text, mode="eval").body
        except SyntaxError as error:
            raise ValueError(f"not a Python expression: {text[:80]!r}") from error
        if any(isinstance(n, ast.Name) and n.id.startswith(prefix) for n in ast.walk(tree)):
            raise ValueError(f"{text[:80]!r} names a temporary (prefix {prefix!r})")
        roots.append(forest.add(tree))
    names: dict[int, str] = {}
    assignments: list[tuple[str, str]] = []

    def rebuilt(index: int) -> ast.AST:
        cls, fields = forest.nodes[index]
        values = {}
        for name, value in fields:
            if isinstance(value, int):
                values[name] = used(value)
            elif isinstance(value, list):
                values[name] = [used(v) if isinstance(v, int) else v[1] for v in value]
            else:
                values[name] = value[1]
        return cls(**values)

    def used(index: int) -> ast.AST:
        """The subtree `index` where it is used: a temporary's name if it occurs twice or more."""
        if index in names:
            return ast.Name(names[index], ast.Load())
        node = rebuilt(index)
        if forest.occurrences[index] < 2 or isinstance(node, _LEAVES):
            return node
        names[index] = f"{prefix}{len(assignments)}"
        assignments.append((names[index], ast.unparse(node)))
        return ast.Name(names[index], ast.Load())

    expressions = [ast.unparse(used(root)) for root in roots]
    return assignments, expressions
