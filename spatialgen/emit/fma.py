"""The FMA form in C: every kernel lowered for a fused multiply-add FPU
(:func:`spatialgen.fuse.fma_form`), each fused operation printed as C99's
``fma``/``fmaf``, so that the result is the same bits whatever the compiler's
-O level, -march and contraction setting (but GCC's cross-statement
``-ffp-contract=fast``, the default of its GNU modes; see the header).

    c/<package>_fma.h, .c    k_fma, k_fma_f32 (one element), k_batch_fma, k_batch_fma_f32
                             (n elements, each operand with its own stride, 0 broadcasts)

The paper-form files (:mod:`spatialgen.emit.c`) are untouched: this module only
reads their op tables. The batch functions take ``k_batch``'s arguments, in the
plain loop (no broadcast split, no blocking), so that a caller swaps one for the
other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from spatialgen.cost import FMA, PAPER, Counts
from spatialgen.emit import base
from spatialgen.emit.base import (
    EmitContext,
    Emitted,
    Printer,
    Syntax,
    call,
    doc_lines,
    render_template,
)
from spatialgen.emit.batch import BATCH_SUFFIX, F32_SUFFIX, f32_literal, fresh, port_names
from spatialgen.emit.body import sequential
from spatialgen.emit.c import C_OPS, C_OPS_F32
from spatialgen.emit.unit import Emission, Unit
from spatialgen.fuse import fma_form
from spatialgen.ir import Kernel, Op

FMA_SUFFIX = "_fma"
FMA_OPS = {**C_OPS, Op.FMA: call("fma")}
FMA_OPS_F32 = {**C_OPS_F32, Op.FMA: call("fmaf")}


@dataclass(frozen=True)
class FmaFunction:
    """One C function of the FMA form, as the templates lay it out."""

    name: str
    params: str
    doc: list[str]
    statements: list[str]


def _syntax(real: str) -> Syntax:
    return Syntax(assign="const {kind} {lhs} = {rhs}", comment="//", end=";", real=real,
                  boolean="int", unread="(void){};")  # fmt: skip


def _params(k: Kernel, restrict: str, real: str) -> str:
    return ", ".join([f"const {real} *{restrict} {p.name}" for p in k.inputs]
                     + [f"{real} *{restrict} {p.name}" for p in k.outputs])  # fmt: skip


def _batch(
    k: Kernel, restrict: str, real: str, body: list[str]
) -> tuple[str, list[str], list[str]]:
    """The parameters, statements and doc line of the plain strided loop over ``body``."""
    local = set(port_names(k))
    n = fresh("n", local)
    i = fresh("i", local | {n})
    local |= {n, i}
    params, rebind = [f"ptrdiff_t {n}"], []
    for p, const in [*((p, "const ") for p in k.inputs), *((p, "") for p in k.outputs)]:
        ptr = fresh(f"{p.name}_base", local)
        stride = fresh(f"{p.name}_stride", local | {ptr})
        local |= {ptr, stride}
        params += [f"{const}{real} *{restrict} {ptr}", f"ptrdiff_t {stride}"]
        rebind.append(f"    {const}{real} *const {p.name} = {ptr} + {i} * {stride};")
    loop = [f"for (ptrdiff_t {i} = 0; {i} < {n}; ++{i}) {{", *rebind,
            *(f"    {s}" for s in body), "}"]  # fmt: skip
    what = [f"on {n} elements: element {i} of operand X is X_base + {i} * X_stride",
            f"(a stride counts {real} values; 0 broadcasts an input)."]  # fmt: skip
    return ", ".join(params), loop, what


def counts_lines(paper: Counts, fused: Counts) -> list[str]:
    """What a header comment states of an FMA-form function's cost."""
    return [f"Cost of the FMA form (fma convention, as this code runs): {fused.summary()};",
            f"of the paper form (paper convention): {paper.summary()}."]  # fmt: skip


@dataclass(frozen=True)
class FmaTarget:
    """The FMA form's C files, beside the C target's (written when ``c`` is)."""

    name: str = "c"
    template_dir: str = "c"

    def render(self, units: Sequence[Unit], ctx: EmitContext) -> Emission:
        """``c/<package>_fma.{h,c}`` and every function they define."""
        macro = ctx.package.upper()
        restrict = f"{macro}_RESTRICT"
        stem = f"{ctx.package}_fma"
        functions: list[FmaFunction] = []
        entries: list[Emitted] = []
        forms = ((base.FLOAT64, "double", Printer(FMA_OPS), ""),
                 (base.FLOAT32, "float", Printer(FMA_OPS_F32, literal=f32_literal),
                  F32_SUFFIX))  # fmt: skip
        for u in units:
            ck = u.costed
            for precision, real, printer, suffix in forms:
                paper = ck.kernel if precision == base.FLOAT64 else u.float32
                k = fma_form(paper)
                body = statements(k, printer, real)
                cost = counts_lines(PAPER.count(paper), FMA.count(k))
                doc = doc_lines(ck, ctx)
                head = [*(k.doc.splitlines() or [k.name]), "",
                        f"The FMA form{' in float' if real == 'float' else ''} of "
                        f"{ctx.c_symbol(k.name)}: each fused multiply-add an explicit "
                        f"{'fmaf' if real == 'float' else 'fma'}(),",
                        "divisions by one divisor as one reciprocal and multiplies.", *cost, "",
                        *doc[doc.index("Args:"):]]  # fmt: skip
                head = [line.replace("*/", "* /") for line in head]  # cannot close the comment
                scalar = FmaFunction(ctx.c_symbol(k.name) + FMA_SUFFIX + suffix,
                                     _params(k, restrict, real), head, body)  # fmt: skip
                params, loop, what = _batch(k, restrict, real, body)
                doc_batch = [f"{scalar.name} {what[0]}", *what[1:],
                             "Outputs must not overlap inputs or each other.", *cost]  # fmt: skip
                batch = FmaFunction(ctx.c_symbol(k.name) + BATCH_SUFFIX + FMA_SUFFIX + suffix,
                                    params, doc_batch, loop)  # fmt: skip
                for view, form in ((scalar, "fma"), (batch, "batch_fma")):
                    functions.append(view)
                    entries.append(Emitted(k.name, "c", form, precision, view.name,
                                           f"c/{stem}.c"))  # fmt: skip
        layout: dict[str, object] = {"package": ctx.package, "stem": stem, "restrict": restrict,
                                     "guard": f"{stem.upper()}_H", "kernels": functions,
                                     "prefix": ctx.c_symbol("")}  # fmt: skip
        files = {f"c/{stem}.{ext}": render_template(self.template_dir, f"fma.{ext}.jinja", "//",
                                                    "", **layout)
                 for ext in ("h", "c")}  # fmt: skip
        return Emission(files, entries)


def statements(k: Kernel, printer: Printer, real: str) -> list[str]:
    """The FMA-form kernel's statements in program order, then its stores."""
    return base.statements(sequential(k), printer, _syntax(real))
