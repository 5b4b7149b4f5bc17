"""Declaring an operation: typed inputs and outputs in the shared layouts, and a
symbolic body.

The catalogue and user spec files use the same declaration::

    from spatialgen.spec import HT, Vec3, operation

    @operation(section="4.2.1, Eq. (22)")
    def ht_apply(T: HT, v: Vec3) -> Vec3:
        '''Transform a point: R v + p.'''
        n = T.n                      # o x a, recovered
        return n * v[0] + T.o * v[1] + T.a * v[2] + T.p

The decorator turns the function into an :class:`Operation`. Parameters are
annotated with a :class:`Layout`; the body receives a symbolic *view* of each
input (``HT`` gives ``.o .a .p .n``, ``QV`` gives ``.q .p``, ``Quat`` is an
:class:`~spatialgen.algebra.Quat`, vectors are sympy columns) and returns a
view, a sympy column or a sequence of expressions of the output's size.
Several outputs are declared with ``outputs={"name": Layout, ...}`` and returned
as a tuple in that order.

What the operation assumes of its inputs is declared too: ``unit=("q",)`` says
that input ``q`` is a unit quaternion (or a unit vector, or an orthonormal frame);
by default the rigid transforms (HT, QV) are assumed rigid and nothing else is
(``unit=()`` assumes nothing: a normalizer's inputs). The build's rewrite stage
(:mod:`spatialgen.rewrite`) searches for a cheaper program that is equal under
these assumptions, and every form's documentation states them.

    Operation(name, inputs: (Port...), outputs: (Port...), body, doc, section,
              reference, unit, search)
    Port(name, layout)      Layout(name, size, fields, view)
"""

from __future__ import annotations

import importlib.util
import inspect
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sympy as sp

from spatialgen.algebra import Quat, bindings, cross, vec3
from spatialgen.errors import UserError
from spatialgen.layouts import (  # noqa: F401 - re-exported: a spec imports the layouts from here
    HT,
    QV,
    Layout,
    Mat34,
    Port,
    Quat4,
    Scalar,
    Signs,
    Vec,
    Vec3,
)
from spatialgen.names import reserved_reason


class SpecError(UserError):
    """An ill-formed operation declaration; the message says what to change."""


EPSILON = sp.Symbol("epsilon", positive=True)
"""The machine epsilon of the precision an operation is lowered for: a body states
a tolerance relative to the working precision with it (``64 * EPSILON``), and
:func:`spatialgen.lower.lower` binds it per precision (``PRECISIONS``)."""

PRECISIONS: dict[str, float] = {"float64": 2.0**-52, "float32": 2.0**-23}
"""The precisions an operation is lowered for, each with its machine epsilon."""


@dataclass(frozen=True)
class HTView:
    """A stored homogeneous transform (o, a, p); n = o x a is recovered on use."""

    o: sp.Matrix
    a: sp.Matrix
    p: sp.Matrix

    @property
    def n(self) -> sp.Matrix:
        """The recovered normal vector n = o x a (6 mul, 3 add, Sec. 4.2.1)."""
        return cross(self.o, self.a)

    @property
    def R(self) -> sp.Matrix:  # noqa: N802 - the matrix is called R everywhere
        """The rotation matrix [n o a] (columns)."""
        return sp.Matrix.hstack(self.n, self.o, self.a)

    def elems(self) -> list[sp.Expr]:
        return [*self.o, *self.a, *self.p]


@dataclass(frozen=True)
class QVView:
    """A quaternion/vector pair (q, p)."""

    q: Quat
    p: sp.Matrix

    def elems(self) -> list[sp.Expr]:
        return [*self.q.elems(), *self.p]


@dataclass(frozen=True)
class Mat34View:
    """A full rigid transform [R | p], 3x4 row-major."""

    R: sp.Matrix  # noqa: N815
    p: sp.Matrix

    def elems(self) -> list[sp.Expr]:
        return [e for i in range(3) for e in [*self.R.row(i), self.p[i]]]


def _ht_view(e: list[sp.Expr]) -> HTView:
    return HTView(vec3(e[0:3]), vec3(e[3:6]), vec3(e[6:9]))


def _qv_view(e: list[sp.Expr]) -> QVView:
    return QVView(Quat.from_elems(e[0:4]), vec3(e[4:7]))


def _mat34_view(e: list[sp.Expr]) -> Mat34View:
    rows = [e[4 * i : 4 * i + 3] for i in range(3)]
    return Mat34View(sp.Matrix(rows), vec3([e[3], e[7], e[11]]))


def _column_view(e: list[sp.Expr]) -> sp.Matrix:
    return sp.Matrix(len(e), 1, e)


def _scalar_view(e: list[sp.Expr]) -> sp.Expr:
    return e[0]


# How the body of an operation sees an input of each kind of layout.
VIEWS: dict[str, Callable[[list[sp.Expr]], Any]] = {
    "ht": _ht_view,
    "qv": _qv_view,
    "quat": Quat.from_elems,
    "mat34": _mat34_view,
    "scalar": _scalar_view,
    "column": _column_view,
}


@dataclass(frozen=True)
class Traced:
    """An operation's body evaluated on symbols: the input symbol of each
    (port, index), the materialized values (``algebra.let``) in order, and the
    expression of each output (port, index)."""

    inputs: tuple[tuple[sp.Symbol, str, int], ...]
    bindings: tuple[tuple[sp.Symbol, sp.Expr], ...]
    outputs: tuple[tuple[str, int, sp.Expr], ...]


@dataclass(frozen=True)
class Operation:
    """A declared operation: the unit that is lowered, counted and emitted."""

    name: str
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    body: Callable[..., Any] = field(compare=False, repr=False)
    doc: str = ""
    section: str = ""
    reference: Callable[..., Any] | None = field(default=None, compare=False, repr=False)
    unit: tuple[str, ...] = ()  # the inputs assumed unit (see :func:`operation`)
    search: bool = True  # run the rewrite stage on it (off for hand-derived forms)

    def assumptions(self) -> list[str]:
        """What the kernel assumes of its inputs, one phrase per input declared unit."""
        layouts = {p.name: p.layout for p in self.inputs}
        return [UNIT_PHRASES.get(layouts[n].kind, "{} is a unit vector").format(n)
                for n in self.unit]  # fmt: skip

    def documentation(self) -> str:
        """The docstring of every form: the operation's own text and its assumptions."""
        said = self.assumptions()
        if not said:
            return self.doc
        text = "Assumes " + "; ".join(said) + ": other inputs give other results."
        return f"{self.doc}\n\n{text}" if self.doc else text

    def signature(self) -> str:
        """``name(T: HT[9], v: Vec3[3]) -> out: Vec3[3]`` for docs and listings."""
        ins = ", ".join(f"{p.name}: {p.layout.name}[{p.layout.size}]" for p in self.inputs)
        outs = ", ".join(f"{p.name}: {p.layout.name}[{p.layout.size}]" for p in self.outputs)
        return f"{self.name}({ins}) -> {outs}"

    def trace(self) -> Traced:
        """Evaluate the body on fresh symbols and check what it returns."""
        symbols: list[tuple[sp.Symbol, str, int]] = []
        views = []
        for port in self.inputs:
            elems = [sp.Symbol(f"{port.name}_{i}", real=True) for i in range(port.layout.size)]
            symbols += [(s, port.name, i) for i, s in enumerate(elems)]
            views.append(VIEWS[port.layout.kind](elems))
        with bindings() as frame:
            try:
                result = self.body(*views)
            except SpecError:
                raise
            except Exception as exc:  # a user's body: its failure is theirs, in one line
                raise SpecError(
                    f"operation {self.name!r}: its body raised {type(exc).__name__}: {exc}"
                ) from exc
        parts = result if len(self.outputs) > 1 else (result,)
        if not isinstance(parts, tuple) or len(parts) != len(self.outputs):
            raise SpecError(
                f"operation {self.name!r}: the body must return a tuple of "
                f"{len(self.outputs)} values, one per output"
            )
        known = {s for s, _, _ in symbols} | {s for s, _ in frame} | {EPSILON}
        outputs: list[tuple[str, int, sp.Expr]] = []
        for port, part in zip(self.outputs, parts, strict=True):
            elems = _flatten(part)
            if len(elems) != port.layout.size:
                raise SpecError(
                    f"operation {self.name!r}: output {port.name!r} is declared "
                    f"{port.layout.name} ({port.layout.size} values) but the body "
                    f"returned {len(elems)}"
                )
            for i, e in enumerate(elems):
                e = sp.sympify(e)
                stray = sorted(str(s) for s in e.free_symbols - known)
                if stray:
                    raise SpecError(
                        f"operation {self.name!r}: output {port.name}[{i}] uses "
                        f"{', '.join(stray)}, which are not inputs; declare them as inputs"
                    )
                outputs.append((port.name, i, e))
        return Traced(tuple(symbols), tuple(frame), tuple(outputs))


UNIT_PHRASES = {
    "quat": "{} is a unit quaternion (s^2 + x^2 + y^2 + z^2 = 1)",
    "qv": "{}.q is a unit quaternion",
    "ht": "{}'s o and a are orthonormal",
}
"""How a kernel's documentation states that an input is unit, by layout kind."""


def _unit_ports(name: str, ins: Sequence[Port], unit: Sequence[str] | None) -> tuple[str, ...]:
    """The inputs assumed unit: ``unit`` as given, checked, or the layouts' defaults."""
    if unit is None:
        return tuple(p.name for p in ins if p.layout.unit)
    if isinstance(unit, str):
        raise SpecError(f"operation {name!r}: unit= takes a sequence of input names, "
                        f"e.g. unit=({unit!r},)")  # fmt: skip
    layouts = {p.name: p.layout for p in ins}
    for port in unit:
        layout = layouts.get(port)
        if layout is None:
            raise SpecError(f"operation {name!r}: unit= names {port!r}, which is not an input "
                            f"(inputs: {', '.join(layouts)})")  # fmt: skip
        if layout.kind not in UNIT_PHRASES and layout.size != 3:
            raise SpecError(f"operation {name!r}: input {port!r} is {layout.name}, which has no "
                            "unit form (a unit quaternion, QV, HT or 3-vector)")  # fmt: skip
    if len(set(unit)) != len(unit):
        raise SpecError(f"operation {name!r}: unit= repeats a name: {', '.join(unit)}")
    return tuple(unit)


def _flatten(value: Any) -> list[sp.Expr]:
    if hasattr(value, "elems"):
        return list(value.elems())
    if isinstance(value, sp.MatrixBase):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [e for v in value for e in _flatten(v)]
    return [value]


def _check_identifier(what: str, name: str) -> None:
    if not name.isidentifier() or not name.isascii() or name.startswith("_"):
        raise SpecError(
            f"{what} {name!r} is not usable in every target; use an ASCII identifier "
            "that does not start with '_'"
        )
    why = reserved_reason(name)
    if why:
        raise SpecError(f"{what} {name!r} is {why}; rename it")


def operation(
    *,
    section: str = "",
    outputs: dict[str, Layout] | None = None,
    reference: Callable[..., Any] | None = None,
    unit: Sequence[str] | None = None,
    search: bool = True,
) -> Callable[[Callable[..., Any]], Operation]:
    """Declare an operation from an annotated function.

    Args:
        section: the paper section and equation the operation reproduces (free text).
        outputs: named outputs, for an operation with more than one; otherwise the
            return annotation gives the single output, named ``out``.
        reference: an optional independent numpy function ``f(*inputs) -> outputs``
            taking and returning arrays of shape (N, size); verification compares
            the generated kernels with it.
        unit: the inputs assumed unit: a Quat a unit quaternion, a QV's q a unit
            quaternion, an HT's o and a orthonormal, a Vec3 a unit vector. The
            default assumes the HT and QV inputs rigid and nothing else; ``()``
            assumes nothing. The rewrite stage may use them (a rotation written
            ``q * (0, v) * q.conj()`` costs 15 mul, 12 add for a unit ``q``,
            24, 17 otherwise), and the kernels' documentation states them.
        search: run the rewrite stage on it (the catalogue's hand-derived forms,
            at which the stage finds nothing cheaper, turn it off to save time).
    """

    def wrap(func: Callable[..., Any]) -> Operation:
        name = func.__name__
        _check_identifier("operation name", name)
        try:
            hints = inspect.get_annotations(func, eval_str=True)
        except Exception as exc:  # a user's annotation that does not evaluate
            raise SpecError(f"operation {name!r}: its annotations do not evaluate: {exc}") from exc
        params = list(inspect.signature(func).parameters)
        if not params:
            raise SpecError(f"operation {name!r} takes no inputs")
        ins = []
        for p in params:
            layout = hints.get(p)
            if not isinstance(layout, Layout):
                raise SpecError(
                    f"operation {name!r}: parameter {p!r} must be annotated with a layout "
                    "(HT, QV, Quat4, Vec3, Mat34, Scalar or Vec(n))"
                )
            _check_identifier(f"operation {name!r}: parameter", p)
            ins.append(Port(p, layout))
        if outputs is None:
            ret = hints.get("return")
            if not isinstance(ret, Layout):
                raise SpecError(
                    f"operation {name!r}: annotate the return with a layout, "
                    "or pass outputs={...} to @operation"
                )
            outs = [Port("out", ret)]
        else:
            outs = [Port(k, v) for k, v in outputs.items()]
            for port in outs:
                _check_identifier(f"operation {name!r}: output", port.name)
                if not isinstance(port.layout, Layout):
                    raise SpecError(f"operation {name!r}: output {port.name!r} needs a layout")
        names = [p.name for p in ins + outs]
        if len(set(names)) != len(names):
            raise SpecError(f"operation {name!r}: argument names repeat: {', '.join(names)}")
        return Operation(
            name=name,
            inputs=tuple(ins),
            outputs=tuple(outs),
            body=func,
            doc=inspect.cleandoc(func.__doc__ or ""),
            section=section,
            reference=reference,
            unit=_unit_ports(name, ins, unit),
            search=search,
        )

    return wrap


def collect(namespace: dict[str, Any]) -> list[Operation]:
    """The operations declared in a module namespace, in declaration order."""
    return [v for v in namespace.values() if isinstance(v, Operation)]


def check_unique(ops: Sequence[Operation]) -> None:
    seen: set[str] = set()
    for op in ops:
        if op.name in seen:
            raise SpecError(f"operation {op.name!r} is declared twice")
        seen.add(op.name)


def load_spec_file(path: Path) -> list[Operation]:
    """Import a user's spec file and return the operations it declares.

    Raises:
        SpecError: the file is missing, does not import, or declares nothing.
    """
    if not path.is_file():
        raise SpecError(f"spec file {path} does not exist; give the path of a .py file")
    module_name = f"spatialgen_user_spec_{path.stem}"
    loader_spec = importlib.util.spec_from_file_location(module_name, path)
    if loader_spec is None or loader_spec.loader is None:
        raise SpecError(f"spec file {path} is not a Python file")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[module_name] = module  # dataclasses and typing look modules up by name
    try:
        loader_spec.loader.exec_module(module)
    except SpecError as exc:
        raise SpecError(f"spec file {path}: {exc}") from exc
    except Exception as exc:  # whatever the user's code raises, reported in one line
        raise SpecError(f"spec file {path} failed to import: {type(exc).__name__}: {exc}") from exc
    except SystemExit as exc:  # a spec is Python run as setup.py is; it may not end the build
        raise SpecError(
            f"spec file {path} called sys.exit({exc.code!r}) while it was imported; "
            "a spec declares operations and returns"
        ) from exc
    finally:
        sys.modules.pop(module_name, None)
    ops = collect(vars(module))
    if not ops:
        raise SpecError(
            f"spec file {path} declares no operation; decorate a function with "
            "@spatialgen.spec.operation(...)"
        )
    check_unique(ops)
    for op in ops:
        op.trace()  # an ill-formed body fails here, before anything is generated
    return ops
