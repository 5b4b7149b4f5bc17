"""What the Numba kernels need: the one decorator they are compiled with, the
check of an argument's type (decided when Numba compiles, so it costs nothing at
run time), and the lazy construction of the generalized ufuncs and the
structure-of-arrays forms of ``batch``.

Each kernel is one numpy ufunc with a float32 and a float64 loop (numpy picks
the loop from the inputs' dtypes, or from ``dtype=``), named as the user calls
it and picklable by module and name (dask's process schedulers send it so).
Each loop is a generated function of numpy's loop signature (``args, dims,
steps, data``), compiled as a C callback: it calls the element function (the
scalar body, inlined) on :func:`view` s of each operand, so that the loop over
the elements is one machine loop with no call per element. (Numba's own gufunc
wrapper calls the element function once per element, passing every operand as
an array structure: that call cost more than the body of the small kernels.)
The float32 body is not the float64 body: its literals and functions are float32.
"""

import contextlib
import functools
import inspect
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numba
import numpy as np
from llvmlite import ir as llvm
from numba import types
from numba.core import cgutils
from numba.core.compiler import Compiler
from numba.core.compiler_lock import global_compiler_lock
from numba.core.registry import cpu_target
from numba.extending import intrinsic, overload
from numba.np.ufunc import _internal  # type: ignore[attr-defined] # numpy's ufunc from loops
from numba.np.ufunc.parallel import _launch_threads
from numba.np.ufunc.ufuncbuilder import parse_identity


def cached(decorator: Callable[..., Any], fn: Any, **options: Any) -> Any:
    """``decorator(cache=True, **options)(fn)``; where Numba finds no folder to write
    ``fn``'s cache in (a read-only install and no writable user cache folder: it
    raises), the same uncached, compiled again in each process, with one warning
    per file that says how to keep it."""
    try:
        return decorator(cache=True, **options)(fn)
    except RuntimeError as exc:
        if "no locator available" not in str(exc):
            raise
    source = getattr(getattr(fn, "__code__", None), "co_filename", "?")
    if source not in _UNCACHED:
        _UNCACHED.add(source)
        warnings.warn(
            f"Numba cannot write its cache for {source} (its folder and the user cache "
            "folder are read-only): the kernels are compiled again in each process; set "
            "NUMBA_CACHE_DIR to a writable folder to keep them",
            NumbaCacheWarning, stacklevel=3,
        )  # fmt: skip
    return decorator(cache=False, **options)(fn)


class NumbaCacheWarning(UserWarning):
    """Numba's compiled kernels cannot be cached (see :func:`cached`)."""


_UNCACHED: set[str] = set()  # the files warned of


# error_model="numpy": a division by zero gives inf or NaN, as in C. forceinline:
# LLVM inlines a kernel into each caller (a user's @njit loop, a gufunc or soa loop)
# whatever its size; left to its own judgement, it did not inline a kernel that
# raises on bad arguments (3x slower in a loop). Inlined by LLVM, not by Numba
# (inline="always"), a body is typed and lowered once per signature, not once per
# call site: the verified forms of a build compile in about half the time.
def jit(fn: Any) -> Any:
    """The decorator of every kernel: ``numba.njit`` cached (see :func:`cached`)."""
    return cached(numba.njit, fn, error_model="numpy", forceinline=True)


F32_SUFFIX = "_f32"
PARALLEL_SUFFIX = "_parallel"
SOA_SUFFIX = "_soa"
# name suffix -> (the float32 alias, split across threads)
VARIANTS = {
    "": (False, False),
    F32_SUFFIX: (True, False),
    PARALLEL_SUFFIX: (False, True),
    F32_SUFFIX + PARALLEL_SUFFIX: (True, True),
}
# numpy's inner-loop signature: void loop(char **args, npy_intp *dims, npy_intp *steps, void *data)
LOOP = types.void(
    types.CPointer(types.voidptr), types.CPointer(types.intp), types.CPointer(types.intp),
    types.voidptr,
)


def vector(x: Any, size: int) -> bool:
    """Whether ``x`` is a one-dimensional float64 array of ``size`` values (in Python:
    always; under Numba, whether it is such an array is a constant of its type, and
    anything else, a scalar included, is False without a ``len`` to type)."""
    return True


def _float64_vector(x: Any, writable: bool = False) -> bool:
    """Whether Numba type ``x`` is a one-dimensional float64 array (and writable)."""
    return (isinstance(x, types.Array) and x.ndim == 1 and x.dtype == types.float64
            and (x.mutable or not writable))  # fmt: skip


@overload(vector)
def _vector(x, size):  # type: ignore[no-untyped-def] # numba: the typing and the lambdas' names must agree
    ok = _float64_vector(x)
    return (lambda x, size: len(x) == size) if ok else (lambda x, size: False)


def writable_vector(x: Any, size: int) -> bool:
    """Whether ``x`` is a writable one-dimensional float64 array of ``size`` values
    (see :func:`vector`)."""
    return True


@overload(writable_vector)
def _writable_vector(x, size):  # type: ignore[no-untyped-def] # numba
    ok = _float64_vector(x, writable=True)
    return (lambda x, size: len(x) == size) if ok else (lambda x, size: False)


def operand(x: Any) -> Any:
    """``x`` where :func:`vector` holds, else an empty float64 array: what a kernel
    reads once its check has refused any other argument (so that Numba can type the
    body whatever the argument's type; the empty array is never read)."""
    return x


@overload(operand)
def _operand(x):  # type: ignore[no-untyped-def] # numba
    return (lambda x: x) if _float64_vector(x) else (lambda x: np.empty(0))


def output(x: Any) -> Any:
    """``x`` where :func:`writable_vector` holds, else an empty float64 array (see
    :func:`operand`)."""
    return x


@overload(output)
def _output(x):  # type: ignore[no-untyped-def] # numba
    return (lambda x: x) if _float64_vector(x, writable=True) else (lambda x: np.empty(0))


@jit
def sign(x: float) -> bool:
    """Whether ``x`` is exactly +1 or -1 (the arrays are float, so no boolean)."""
    return x == 1.0 or x == -1.0


@intrinsic
def view(typingctx, base, offset, size, stride, dtype):  # type: ignore[no-untyped-def] # numba
    """The ``size`` values of type ``dtype`` at byte ``offset`` from pointer ``base``,
    ``stride`` bytes apart, as a one-dimensional array: one operand of one element in
    a gufunc loop. Nothing is checked (the loop checked the sizes); with a constant
    ``stride`` every load and store is at a constant offset, as in the C."""
    array = types.Array(dtype.dtype, 1, "A")

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        base_v, offset_v, size_v, stride_v, _ = args
        intp = [context.cast(builder, v, t, types.intp)
                for v, t in zip((offset_v, size_v, stride_v), signature.args[1:4], strict=True)]
        ary = context.make_array(array)(context, builder)
        itemsize = context.get_abi_sizeof(context.get_data_type(array.dtype))
        context.populate_array(
            ary, data=builder.bitcast(builder.gep(base_v, [intp[0]]), ary.data.type),
            shape=cgutils.pack_array(builder, [intp[1]]),
            strides=cgutils.pack_array(builder, [intp[2]]),
            itemsize=context.get_constant(types.intp, itemsize), meminfo=None,
        )  # fmt: skip
        return ary._getvalue()

    return array(base, offset, size, stride, dtype), codegen


@jit
def overlap(a: Any, b: Any) -> bool:
    """Whether two C-contiguous arrays share a byte (their ranges of memory overlap)."""
    a0, b0 = a.ctypes.data, b.ctypes.data
    return a0 < b0 + b.nbytes and b0 < a0 + a.nbytes


def column(matrix: Any, index: int) -> Any:
    """Column ``index`` of a two-dimensional array, as a one-dimensional array: the
    values of element ``index`` of a structure-of-arrays operand. (Under Numba, of
    the same type as a gufunc loop's :func:`view` s, so that the element function
    is compiled once for both.)"""
    return matrix[:, index]


@overload(column, inline="always")  # a call left to LLVM to inline stops vectorization
def _column(matrix, index):  # type: ignore[no-untyped-def] # numba
    if isinstance(matrix, types.Array) and matrix.ndim == 2:
        return lambda matrix, index: _column_view(matrix, index)
    return None


@intrinsic
def _column_view(typingctx, matrix, index):  # type: ignore[no-untyped-def] # numba
    """:func:`column` under Numba: a view of the column, nothing checked."""
    if not (isinstance(matrix, types.Array) and matrix.ndim == 2):
        return None
    array = types.Array(matrix.dtype, 1, "A")

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        matrix_v, index_v = args
        src = context.make_array(signature.args[0])(context, builder, matrix_v)
        i = context.cast(builder, index_v, signature.args[1], types.intp)
        ary = context.make_array(array)(context, builder)
        context.populate_array(
            ary, data=builder.gep(src.data, [i]),
            shape=cgutils.pack_array(builder, [cgutils.unpack_tuple(builder, src.shape)[0]]),
            strides=cgutils.pack_array(builder, [cgutils.unpack_tuple(builder, src.strides)[0]]),
            itemsize=src.itemsize, meminfo=None,
        )  # fmt: skip
        return ary._getvalue()

    return array(matrix, index), codegen


@intrinsic(prefer_literal=True)
def fail(typingctx, message):  # type: ignore[no-untyped-def] # numba
    """Set ``ValueError(message)``, which numpy raises when the loop returns (a loop
    compiled as a C callback cannot raise; numpy's loops report errors so)."""
    if not isinstance(message, types.StringLiteral):
        return None
    text = message.literal_value

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        pyapi = context.get_python_api(builder)
        gil = pyapi.gil_ensure()
        pyapi.err_set_string("PyExc_ValueError", text)
        pyapi.gil_release(gil)
        return context.get_dummy_value()

    return types.none(message), codegen


def _public(fn: Callable[..., Any], name: str, module: str, doc: str | None) -> Any:
    """``fn`` named as the module's attribute ``name``, where pickle finds it (dask's
    process schedulers send it so). The forms of ``batch`` that are not numpy ufuncs
    are plain functions: calling a class instance cost 0.25-0.45 us more, a tenth to
    a sixth of a whole call at 1,000 elements."""
    fn.__name__ = fn.__qualname__ = name
    fn.__module__, fn.__doc__ = module, doc
    return fn


def batch_kernel(name: str, module: str, signature: str, gufunc: Any,
                 templates: tuple[Any, ...]) -> Any:  # fmt: skip
    """A gufunc whose output layouts no input has, called as if it had none: the
    shape templates Numba needs are supplied here (float32 ones, which every loop
    takes, so that they do not change which loop numpy picks). ``.signature`` is
    the public one (no templates), ``.gufunc`` the gufunc itself."""

    def kernel(*args: Any, **kwargs: Any) -> Any:
        return gufunc(*args, *templates, **kwargs)

    kernel.signature, kernel.gufunc = signature, gufunc  # type: ignore[attr-defined]
    return _public(kernel, name, module, gufunc.__doc__)


def float32_form(name: str, module: str, kernel: Any) -> Any:
    """``k_f32``: kernel ``k`` computing in float32 whatever float dtype it is given."""

    def k_f32(*args: Any, **kwargs: Any) -> Any:
        return kernel(*args, dtype=np.float32, **kwargs)

    k_f32.signature, k_f32.kernel = kernel.signature, kernel  # type: ignore[attr-defined]
    doc = f"{kernel.__name__} in float32 arithmetic (its dtype=np.float32 form)."
    return _public(k_f32, name, module, doc)


class _NoAlias(Compiler):
    """Numba's pipeline with every array argument declared ``noalias`` (LLVM's
    ``restrict``): without it LLVM must test each output row against each input row
    before it vectorizes, and gives up past 8 tests (``ht_compose``: 9 output rows,
    18 input rows). :class:`Soa` makes it true: an output never overlaps an input
    (it is computed into a buffer) or another output (refused)."""

    def define_pipelines(self) -> Any:
        self.state.flags.noalias = True
        return super().define_pipelines()


class Soa:
    """Kernel ``k`` on structure-of-arrays operands, one array per kernel component:
    its compiled loops by dtype (float64, float32, each compiled when first called)
    and its checked path. :meth:`function` makes the module's ``k_soa`` of it."""

    def __init__(self, name: str, module: str, loops: Sequence[Any],
                 inputs: Sequence[tuple[str, int, str]],
                 outputs: Sequence[tuple[str, int, str]]) -> None:  # fmt: skip
        self.name, self.module, self.doc = name, module, loops[0].__doc__
        self._functions = dict(zip((np.dtype(np.float64), np.dtype(np.float32)), loops,
                                   strict=True))  # fmt: skip
        # dtype -> the compiled loop (a Numba dispatcher); the fast path's lookup
        self._loops: dict[np.dtype, Any] = {}
        self._inputs, self._outputs = tuple(inputs), tuple(outputs)

    def _expected(self, port: tuple[str, int, str], dtype: Any) -> str:
        name, size, layout = port
        return (f"{name}: a C-contiguous float64 or float32 array of shape ({size}, N), "
                f"{layout}, component-major ({name}[k, i] is value k of element i; "
                f"{dtype} here, as the first input)")  # fmt: skip

    def _error(self, kind: type[Exception], port: tuple[str, int, str], what: str,
               dtype: Any) -> Exception:  # fmt: skip
        return kind(f"{self.name}: {port[0]} {what}; expected {self._expected(port, dtype)}")

    def _check(self, a: Any, port: tuple[str, int, str], dtype: Any, n: int) -> None:
        if not isinstance(a, np.ndarray):
            raise self._error(TypeError, port, f"is a {type(a).__name__}, not a numpy array", dtype)
        if a.dtype != dtype:
            raise self._error(TypeError, port, f"has dtype {a.dtype}", dtype)
        if a.ndim != 2 or a.shape[0] != port[1] or a.shape[1] != n:
            given = f" (N = {n})" if n >= 0 else " (the first input is not 2-D: no N)"
            raise self._error(ValueError, port, f"has shape {a.shape}{given}", dtype)
        if not (a.flags.c_contiguous and a.flags.aligned):
            raise self._error(ValueError, port, "is not C-contiguous and aligned "
                              "(X.T of an (N, size) array is not: np.ascontiguousarray(X.T))",
                              dtype)  # fmt: skip

    def loop(self, dtype: np.dtype, readonly: bool = False) -> Any:
        """The compiled loop of ``dtype`` (a Numba dispatcher): it returns 0, or 1
        (touching nothing) when an operand's shape is wrong, or 2 when an output
        overlaps another operand. It takes writable C-contiguous inputs, which
        Numba's dispatcher then matches exactly (a read-only array would convert, at
        a third of a microsecond a call); ``readonly`` adds the signature for
        read-only inputs, compiled when first asked (its writable one comes from
        Numba's cache), so that they too are an exact match, not a TypeError."""
        # a loop that takes read-only inputs too has two signatures
        if dtype not in self._loops or (readonly and len(self._loops[dtype].signatures) < 2):
            real = numba.from_dtype(dtype)
            outs = [types.Array(real, 2, "C")] * len(self._outputs)
            signatures = [
                types.intp(*[types.Array(real, 2, "C", readonly=r)] * len(self._inputs), *outs)
                for r in ((False, True) if readonly else (False,))
            ]  # fmt: skip
            self._loops[dtype] = cached(
                functools.partial(numba.njit, signatures), self._functions[dtype],
                error_model="numpy", pipeline_class=_NoAlias,
            )  # fmt: skip
        return self._loops[dtype]

    def function(self) -> Callable[..., Any]:
        """The module's ``k_soa``, a plain function (see :func:`_public`).

        Its common case takes as few Python operations as it can (at 1,000 elements
        the checks would cost more than the loop): the compiled loop's signature
        refuses any other type, dtype, number or layout of arrays with a TypeError
        before it starts, and the loop itself any other shape (1) or an output that
        overlaps another operand (2); the checked path then says what is wrong, or
        computes into a buffer."""
        loops, checked, empty = self._loops, self._checked, np.empty
        sizes = tuple(size for _, size, _ in self._outputs)
        one = len(sizes) == 1

        def soa(*inputs: Any, out: Any = None) -> Any:
            try:
                first = inputs[0]
                loop = loops[first.dtype]
                if out is not None:
                    if loop(*inputs, *(out if type(out) is tuple else (out,))) == 0:
                        return out
                elif one:
                    result = empty((sizes[0], first.shape[1]), first.dtype)
                    if loop(*inputs, result) == 0:
                        return result
                else:
                    results = tuple(empty((size, first.shape[1]), first.dtype) for size in sizes)
                    if loop(*inputs, *results) == 0:
                        return results
            except (LookupError, AttributeError, TypeError):  # not the fast path's arguments
                pass
            return checked(inputs, out)

        # what help() and an editor show: the operands by name, not *inputs
        soa.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
            [inspect.Parameter(p, inspect.Parameter.POSITIONAL_ONLY) for p, _, _ in self._inputs]
            + [inspect.Parameter("out", inspect.Parameter.KEYWORD_ONLY, default=None)]
        )
        soa.loop = self.loop  # type: ignore[attr-defined] # the compiled loops, to inspect
        return _public(soa, self.name, self.module, self.doc)

    def _checked(self, inputs: Sequence[Any], out: Any) -> Any:
        """Every argument checked, with an error naming the operand and its layout;
        an output that overlaps an input is computed into a buffer."""
        if len(inputs) != len(self._inputs):
            names = ", ".join(p for p, _, _ in self._inputs)
            raise TypeError(f"{self.name} takes {len(self._inputs)} inputs ({names}), "
                            f"{len(inputs)} given")  # fmt: skip
        first = inputs[0]
        if not isinstance(first, np.ndarray) or first.dtype not in self._functions:
            what = (f"has dtype {first.dtype}" if isinstance(first, np.ndarray)
                    else f"is a {type(first).__name__}, not a numpy array")  # fmt: skip
            raise self._error(TypeError, self._inputs[0], what, "float64 or float32")
        dtype = first.dtype
        n = first.shape[1] if first.ndim == 2 else -1
        for a, port in zip(inputs, self._inputs, strict=True):
            self._check(a, port, dtype, n)
        outs = self._allocated(out, dtype, n)
        # an output overlapping an input is computed into a buffer, as numpy's ufuncs do
        targets = [np.empty_like(o) if any(np.may_share_memory(o, a) for a in inputs) else o
                   for o in outs]  # fmt: skip
        readonly = not all(a.flags.writeable for a in inputs)
        self.loop(dtype, readonly)(*inputs, *targets)
        for o, t in zip(outs, targets, strict=True):
            if t is not o:
                o[...] = t
        if out is not None:
            return out
        return outs[0] if len(outs) == 1 else tuple(outs)

    def _allocated(self, out: Any, dtype: np.dtype, n: int) -> list[np.ndarray]:
        if out is None:
            return [np.empty((size, n), dtype) for _, size, _ in self._outputs]
        outs = list(out) if isinstance(out, tuple) else [out]
        if len(outs) != len(self._outputs):
            raise TypeError(f"{self.name}: out= takes {len(self._outputs)} arrays, "
                            f"{len(outs)} given")  # fmt: skip
        for i, (o, port) in enumerate(zip(outs, self._outputs, strict=True)):
            self._check(o, port, dtype, n)
            if not o.flags.writeable:
                raise self._error(ValueError, port, "is read-only", dtype)
            if any(np.may_share_memory(o, x) for x in outs[:i]):
                raise self._error(ValueError, port, "overlaps another output", dtype)
        return outs


def _arity(layout: str) -> tuple[int, int]:
    """The number of inputs and outputs of a gufunc layout, shape templates included."""
    nin = layout.split("->")[0].count("(")
    return nin, layout.count("(") - nin


# (number of operands, core dimensions) -> the splitting loop's address and library
_SPLITTERS: dict[tuple[int, int], tuple[int, Any]] = {}


def _splitter(nargs: int, ndims: int) -> int:
    """The address of a numpy inner loop that splits the elements across Numba's
    threads and runs the loop whose address is its ``data`` on each part (what
    Numba's parallel gufunc kernel does, with the loop taken from ``data`` instead
    of linked in). Built once per process for each shape of loop: Numba's kernel,
    built for each gufunc, linked and optimized the loop's whole module again
    (0.2 s a kernel, at every first use, as no cache keeps it)."""
    key = (nargs, ndims)
    if key not in _SPLITTERS:
        _launch_threads()  # registers numba_parallel_for and get_num_threads
        context = cpu_target.target_context
        library = context.codegen().create_library("splitter")
        module = library.create_ir_module("splitter")
        byte_ptr = llvm.IntType(8).as_pointer()
        intp = context.get_value_type(types.intp)
        loop = llvm.FunctionType(llvm.VoidType(), [byte_ptr.as_pointer(), intp.as_pointer(),
                                                    intp.as_pointer(), byte_ptr])  # fmt: skip
        # one JIT holds every package's symbols: a name no other copy of this module has
        name = f".splitter.{id(_SPLITTERS)}.{nargs}.{ndims}"
        function = llvm.Function(module, loop, name=name)
        builder = llvm.IRBuilder(function.append_basic_block())
        args, dims, steps, data = function.args
        parallel_for = cgutils.get_or_insert_function(
            module, llvm.FunctionType(llvm.VoidType(), [byte_ptr] * 5 + [intp] * 3),
            "numba_parallel_for",
        )  # fmt: skip
        threads = cgutils.get_or_insert_function(module, llvm.FunctionType(intp, []),
                                                 "get_num_threads")  # fmt: skip
        python = context.get_python_api(builder)
        gil = python.gil_ensure()  # numpy may call with the GIL or without it
        state = python.save_thread()
        arrays = [builder.bitcast(a, byte_ptr) for a in (args, dims, steps)]
        count = builder.call(threads, [])
        builder.call(parallel_for, [data, *arrays, data, intp(ndims), intp(nargs), count])
        python.restore_thread(state)
        python.gil_release(gil)
        builder.ret_void()
        library.add_ir_module(module)
        library.finalize()
        _SPLITTERS[key] = (library.get_pointer_to_function(function.name), library)
    return _SPLITTERS[key][0]


@global_compiler_lock
def _ufunc(name: str, doc: str | None, layout: str, loops: tuple[Any, Any], ntemplates: int,
           parallel: bool) -> Any:  # fmt: skip
    """One numpy gufunc over the loop functions ``loops`` (float32, float64).

    The float32 loop comes first: numpy takes the first loop the inputs cast to
    safely. The shape templates (the last ``ntemplates`` inputs) are float32 in both.
    """
    nin, nout = _arity(layout)
    ndims = len({d.strip() for d in layout.replace("->", ",").strip("()").split("),(")})
    ptrs: list[int | None] = []
    data: list[int | None] = []
    dtypes, keep = [], []
    for fn, real in zip(loops, (np.float32, np.float64), strict=True):
        compiled = cached(functools.partial(numba.cfunc, LOOP), fn, error_model="numpy")
        if parallel:  # the splitter, given the loop as its data
            ptrs.append(_splitter(nin + nout, ndims))
            data.append(compiled.address)
        else:
            ptrs.append(compiled.address)
            data.append(None)
        num, f32 = np.dtype(real).num, np.dtype(np.float32).num
        dtypes.append([num] * (nin - ntemplates) + [f32] * ntemplates + [num] * nout)
        keep.append(compiled)  # the machine code lives as long as the ufunc
    return _internal.fromfunc(
        name, doc, ptrs, dtypes, nin, nout, data, keep, parse_identity(None), layout, (),
    )


def build(kernels: Mapping[str, Any], module: str, name: str, parallel: bool) -> Any:
    """The gufunc of kernel ``name`` (both dtypes), named ``name`` or ``name_parallel``.

    Args:
        kernels: name -> (gufunc layout, public signature, float64 and float32
            loop functions, sizes of the shape templates).
        module: the module the gufunc is an attribute of (where pickle finds it).
        name: the kernel.
        parallel: split the elements across threads.
    """
    layout, public, f64, f32, templates = kernels[name]
    public_name = name + (PARALLEL_SUFFIX if parallel else "")
    gufunc = _ufunc(public_name, f64.__doc__, layout, (f32, f64), len(templates), parallel)
    # Where pickle looks for it; numpy < 2.1 has neither attribute to set, and
    # pickles a ufunc by its name alone, which is public_name already.
    with contextlib.suppress(AttributeError):
        gufunc.__module__, gufunc.__qualname__ = module, public_name
    if not templates:
        return gufunc
    shapes = tuple(np.zeros(size, dtype=np.float32) for size in templates)
    return batch_kernel(public_name, module, public, gufunc, shapes)


def lazy_namespace(
    module_globals: dict[str, Any], kernels: Mapping[str, Any], soa: Mapping[str, Any]
) -> tuple[list[str], Callable[[str], Any], Callable[[], list[str]]]:
    """``__all__``, ``__getattr__`` and ``__dir__`` for a module of gufuncs and
    structure-of-arrays forms built (and cached on disk) the first time each is used.

    Args:
        module_globals: the module's namespace, where each form is kept once built.
        kernels: name -> the gufunc's parts (see :func:`build`).
        soa: name -> (float64 and float32 structure-of-arrays loops, the inputs and
            the outputs as (name, size, layout) each).
    """
    module = module_globals["__name__"]
    names = [name + suffix for name in kernels for suffix in VARIANTS]
    names += [name + SOA_SUFFIX for name in soa]

    def __getattr__(attr: str) -> Any:  # noqa: N807 - the module attribute hook
        name = attr[: -len(SOA_SUFFIX)]
        if attr.endswith(SOA_SUFFIX) and name in soa:
            f64, f32, inputs, outputs = soa[name]
            module_globals[attr] = Soa(attr, module, (f64, f32), inputs, outputs).function()
            return module_globals[attr]
        for suffix in sorted(VARIANTS, key=len, reverse=True):
            name = attr[: len(attr) - len(suffix)] if suffix else attr
            if attr.endswith(suffix) and name in kernels:
                float32, parallel = VARIANTS[suffix]
                base = name + (PARALLEL_SUFFIX if parallel else "")
                if base not in module_globals:
                    module_globals[base] = build(kernels, module, name, parallel)
                if float32:
                    module_globals[attr] = float32_form(attr, module, module_globals[base])
                return module_globals[attr]
        raise AttributeError(f"module {module!r} has no attribute {attr!r}")

    def __dir__() -> list[str]:  # noqa: N807 - the module attribute hook
        return sorted(set(module_globals) | set(names))

    return names, __getattr__, __dir__
