"""The optimization passes keep the value of every program they rewrite."""

from __future__ import annotations

import math

import sympy as sp

from spatialgen.algebra import vec3
from spatialgen.ir import Input, Kernel, Op, Operand, Temp
from spatialgen.lower import lower
from spatialgen.optimize import optimize
from spatialgen.spec import Quat4, Vec3, operation


def evaluate(kernel: Kernel, inputs: dict[str, list[float]]) -> list[float]:
    """A direct interpreter of the IR (a test of the passes, not of the lowering)."""
    env: dict[Temp, float] = {}

    def val(a: Operand) -> float:
        if isinstance(a, Input):
            return inputs[a.port][a.index]
        return env[a] if isinstance(a, Temp) else a

    fns = {
        Op.ADD: lambda a, b: a + b,
        Op.SUB: lambda a, b: a - b,
        Op.MUL: lambda a, b: a * b,
        Op.DIV: lambda a, b: a / b,
        Op.SCALE: lambda a, k: a * k,
        Op.SQRT: math.sqrt,
    }
    for ins in kernel.body:
        env[ins.dest] = fns[ins.op](*[val(a) for a in ins.args])
    return [val(a) for _, _, a in kernel.results]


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
