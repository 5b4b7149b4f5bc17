"""What the batched forms of every target share: names, layout signatures, the
float32 printing of literals, and fresh identifiers.

A batched kernel applies the scalar kernel to ``n`` elements. It wraps the
scalar body unchanged (the same instructions, so the same counts); only the
addressing of the operands differs:

* C: ``<name>_batch(n, X, X_stride, ...)``, operand ``X`` of element ``i`` at
  ``X + i * X_stride`` (a stride counts values, not bytes; 0 broadcasts one
  operand to all ``n``), and the float32 forms ``<name>_f32`` and
  ``<name>_batch_f32``;
* Numba: a generalized ufunc per kernel and dtype, whose layout signature names
  each operand's layout, e.g. ``(ht),(vec3)->(vec3)``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from spatialgen.ir import Kernel
from spatialgen.layouts import Port

BATCH_SUFFIX = "_batch"
F32_SUFFIX = "_f32"


def fresh(base: str, taken: Iterable[str]) -> str:
    """``base``, or ``base`` with underscores appended until no name in ``taken`` is it."""
    used = set(taken)
    name = base
    while name in used:
        name += "_"
    return name


def port_names(kernel: Kernel) -> list[str]:
    return [p.name for p in (*kernel.inputs, *kernel.outputs)]


def dim_symbol(port: Port) -> str:
    """The gufunc core-dimension symbol of a port's layout: ``HT`` -> ``ht``."""
    text = re.sub(r"\W", "_", port.layout.name.lower())
    return text if text[:1].isalpha() else f"d{text}"


def layout_phrase(port: Port) -> str:
    """``T: (..., 9) HT [ox, oy, ...]``: how a batched operand is laid out."""
    return f"{port.name}: (..., {port.layout.size}) {port.layout.name} {port.layout.fields}"


def gufunc_signature(kernel: Kernel) -> tuple[str, list[Port]]:
    """The Numba layout signature and the outputs whose layout no input has.

    Numba refuses an output dimension that no input names; for each such output
    the gufunc takes one more input, a shape template of that layout (its
    values are never read), which the generated wrapper supplies.
    """
    in_dims = [dim_symbol(p) for p in kernel.inputs]
    missing: list[Port] = []
    for p in kernel.outputs:
        sym = dim_symbol(p)
        if sym not in in_dims and all(dim_symbol(m) != sym for m in missing):
            missing.append(p)
    ins = [*in_dims, *(dim_symbol(p) for p in missing)]
    outs = [dim_symbol(p) for p in kernel.outputs]
    return ",".join(f"({d})" for d in ins) + "->" + ",".join(f"({d})" for d in outs), missing


def public_signature(kernel: Kernel) -> str:
    """The layout signature as a user reads it, without shape templates:
    ``(qv)->(ht)``; the one to give ``dask.array.apply_gufunc``."""
    ins = ",".join(f"({dim_symbol(p)})" for p in kernel.inputs)
    outs = ",".join(f"({dim_symbol(p)})" for p in kernel.outputs)
    return f"{ins}->{outs}"


def f32_literal(x: float) -> str:
    """A float literal for C's ``float``: ``2.0f``, ``(-1.0f)``."""
    text = repr(float(x)) + "f"
    return f"({text})" if x < 0 else text
