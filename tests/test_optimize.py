"""The optimization passes keep the value of every program they rewrite."""

from __future__ import annotations

import numpy as np
import sympy as sp

from spatialgen.algebra import vec3
from spatialgen.evaluate import evaluate as evaluate_ir
from spatialgen.ir import Kernel
from spatialgen.lower import lower
from spatialgen.optimize import optimize
from spatialgen.spec import Quat4, Vec3, operation


def evaluate(kernel: Kernel, inputs: dict[str, list[float]]) -> list[float]:
    """The kernel's outputs, in the order of its results, for one case."""
    outs = evaluate_ir(kernel, {k: np.array([v]) for k, v in inputs.items()})
    return [float(outs[port][0, i]) for port, i, _ in kernel.results]


def test_multiplying_by_a_power_of_two_literal_keeps_the_value() -> None:
    # Rotating (0, 0, 0.25) multiplies by the literal 0.25; folding it once picked
    # up the value of an unrelated instruction (z came out 0.3475 instead of 0.2).
    @operation()
    def rotate_quarter(q: Quat4) -> Vec3:
        return q.rotate(vec3([0, 0, 0.25]))

    inputs = {"q": [0.9, 0.1, -0.3, 0.2]}
    raw = lower(rotate_quarter)
    assert evaluate(optimize(raw), inputs) == evaluate(raw, inputs)


def test_dividing_by_one_and_by_two_keeps_the_value() -> None:
    @operation()
    def halves(v: Vec3) -> Vec3:
        return vec3([v[0] / 2 + v[1] / 1, (v[1] * 2) / 4, v[2] / sp.Rational(1, 2)])

    inputs = {"v": [3.0, 5.0, 7.0]}
    raw = lower(halves)
    assert evaluate(optimize(raw), inputs) == [6.5, 2.5, 14.0] == evaluate(raw, inputs)
