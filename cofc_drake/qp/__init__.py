"""The QPs: `box_qp` (the per-knot box QP of the cQP (13), (18), (37), with proxsuite and
exact active-set methods) and `condensed` (the dense QP over a whole window, RTI-MPC's
(29) and the proximal subproblem's), and `state_bounded` (the box QP with a few general
rows: CI's and CII's cQP with one-step-ahead state bounds)."""
