"""Names a build may use: every operation, parameter and package name checked
against what the generated files already use, so that no two things a build
writes can have one name.

A temporary is ``_t<id>`` and every other name of the generated code's own
starts with ``_`` or is listed here; no user name may start with ``_``.
Each operation ``k`` writes ``k``, ``k_f32``, ``k_batch``, ``k_batch_f32``,
``k_parallel``, ``k_f32_parallel``, the FMA form's ``k_fma``, ``k_fma_f32``,
``k_batch_fma``, ``k_batch_fma_f32``, the structure-of-arrays ``k_soa`` and
``k_soa_f32``, and ``k_p<P>``: two operations clash when one
of those names of one is a name of the other.
"""

from __future__ import annotations

import builtins
import keyword
import re
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from spatialgen.errors import UserError

if TYPE_CHECKING:  # spec checks each name with reserved_reason as it is declared
    from spatialgen.spec import Operation

# C99 and the C++ keywords: the header is also read by C++ compilers
C_KEYWORDS = frozenset({
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch", "typedef",
    "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex", "_Imaginary", "bool",
    "true", "false", "alignas", "alignof", "asm", "catch", "class", "constexpr", "delete",
    "explicit", "friend", "mutable", "namespace", "new", "noexcept", "nullptr", "operator",
    "private", "protected", "public", "template", "this", "throw", "try", "typeid", "typename",
    "using", "virtual",
})  # fmt: skip

# What the generated C calls or includes (math.h, stddef.h) and the common C library
# names a kernel of that name would shadow or clash with at link time.
C_LIBRARY = frozenset({
    "acos", "asin", "atan", "atan2", "cos", "sin", "tan", "cosh", "sinh", "tanh", "exp", "log",
    "log10", "log2", "pow", "sqrt", "cbrt", "hypot", "ceil", "floor", "fabs", "fmod", "fmax",
    "fmin", "fma", "fmaf", "copysign", "round", "trunc", "nan", "isnan", "isinf", "signbit",
    "sqrtf", "sinf", "cosf", "atan2f", "fabsf", "fmaxf", "fminf", "copysignf", "abs", "labs", "div",
    "exit", "malloc", "calloc", "realloc", "free", "memcpy", "memmove", "memset", "strlen",
    "printf", "main", "errno", "ptrdiff_t", "size_t", "NULL", "offsetof",
})  # fmt: skip

# Names the generated Python modules use besides ``_``-prefixed ones.
PYTHON_MODULE_NAMES = frozenset({"math", "np", "numba", "KERNELS"})

SUFFIXES = ("_f32", "_batch", "_batch_f32", "_parallel", "_f32_parallel", "_fma", "_fma_f32",
            "_batch_fma", "_batch_fma_f32", "_soa", "_soa_f32")  # fmt: skip
_SCHEDULED = re.compile(r"^(?P<base>.+)_p[0-9]+$")

# Packages a generated package must not shadow besides the standard library.
_IMPORTED = frozenset({"numpy", "numba", "sympy", "jinja2", "scipy", "spatialgen", "dask"})


def reserved_reason(name: str) -> str | None:
    """Why ``name`` cannot be used in every target, or None."""
    if keyword.iskeyword(name) or keyword.issoftkeyword(name):
        return "a Python keyword"
    if name in C_KEYWORDS:
        return "a C or C++ keyword"
    if name in C_LIBRARY:
        return "a C library name the generated C uses or links beside"
    if name in PYTHON_MODULE_NAMES:
        return "a name the generated Python modules use"
    if hasattr(builtins, name):
        return "a Python builtin the generated Python calls or may call"
    return None


def generated_names(op: str) -> tuple[str, ...]:
    """The names of the functions a build writes for operation ``op`` (less ``_p<P>``)."""
    return (op, *(op + s for s in SUFFIXES))


def check_names(ops: Sequence[Operation], package: str, c_prefix: str | None = None) -> None:
    """Every name a build would write is free, or a one-line UserError names both sides.

    Args:
        ops: the operations of the build.
        package: the Python package and C file stem.
        c_prefix: what every exported C symbol starts with (None: ``<package>_``).

    Raises:
        UserError: a name is reserved, or two names of the build would coincide.
    """
    check_package(package)
    if c_prefix is not None and not (c_prefix == "" or (c_prefix + "x").isidentifier()):
        raise UserError(
            f"--c-prefix {c_prefix!r} cannot start a C name: give letters, digits and '_', "
            "not starting with a digit"
        )
    owner: dict[str, str] = {}
    for op in ops:
        why = reserved_reason(op.name)
        if why:
            raise UserError(f"operation {op.name!r} is {why}; rename it")
        for p in (*op.inputs, *op.outputs):
            why = reserved_reason(p.name)
            if why:
                raise UserError(f"operation {op.name!r}: argument {p.name!r} is {why}; rename it")
        for name in generated_names(op.name):
            if name in owner and owner[name] != op.name:
                other = owner[name]
                raise UserError(
                    f"operations {other!r} and {op.name!r} clash: both would write {name!r} "
                    f"(the forms of an operation k are k{', k'.join(SUFFIXES)} and k_p<P>); "
                    "rename one"
                )
            owner[name] = op.name
    for op in ops:
        m = _SCHEDULED.match(op.name)
        if m and m["base"] in owner:
            raise UserError(
                f"operations {m['base']!r} and {op.name!r} clash: {op.name!r} is the name of "
                f"{m['base']!r} scheduled on processors; rename one"
            )


def check_package(package: str) -> None:
    """``package`` can name a Python package and a C file stem without shadowing one.

    Raises:
        UserError: it is not an identifier, is reserved, or shadows a module.
    """
    if not (package.isidentifier() and package.isascii()) or package.startswith("_"):
        raise UserError(
            f"--package {package!r} is not usable: give an ASCII identifier not starting with '_'"
        )
    if package in sys.stdlib_module_names or package in _IMPORTED:
        raise UserError(
            f"--package {package!r} would shadow the module {package!r} that Python or the "
            "kernels import; choose another name"
        )
    why = reserved_reason(package)
    if why:
        raise UserError(f"--package {package!r} is {why}; choose another name")
