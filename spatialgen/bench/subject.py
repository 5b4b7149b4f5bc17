"""What the benchmark times: the committed catalogue's kernels, or the operations of
a user's spec file, built and verified into a temporary folder for the run.

    catalogue(names, c_dir) -> Subject
    with from_spec(path, names) as subject: ...   # the folder is removed after
"""

from __future__ import annotations

import importlib
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from spatialgen import cbatch, pipeline
from spatialgen.cost import Counts
from spatialgen.errors import UserError
from spatialgen.rewrite import search
from spatialgen.spec import Operation
from spatialgen.verify import package_alias

# The package a spec is built into for the bench: its C is linked beside the
# catalogue's (the harness's hand loops call the catalogue), so its symbols must
# differ from spatialkernels_*, whatever package the user builds it into.
SPEC_PACKAGE = "spatialbench"


@dataclass(frozen=True)
class Subject:
    """The kernels one bench run times and where each form of them is.

    Attributes:
        ops: the operations, in the report's order.
        counts: each kernel's operation counts (paper convention).
        c_dir: the folder of their C (None: the installed or checkout's generated/c).
        package: the stem of the C files (``<package>_batch.c``).
        batch: the Numba batch module (``k``, ``k_soa`` of each kernel).
        references: for a spec, each kernel's numpy reference (timed as its numpy
            column); empty for the catalogue, whose numpy codes are in ``baselines``.
        description: what was timed, for the report.
    """

    ops: tuple[Operation, ...]
    counts: dict[str, Counts]
    c_dir: Path | None
    package: str
    batch: ModuleType
    references: dict[str, Any]
    description: str

    @property
    def catalogue(self) -> bool:
        """Whether these are the catalogue's kernels (with hand C, Eigen, the broadcast
        and HT/QV tables, which are written for the catalogue's operations)."""
        return self.package == cbatch.PACKAGE

    def symbol(self, op: Operation, form: str) -> str:
        """The C function of ``op``'s ``form`` (``batch``, ``soa_f32``, ...)."""
        return f"{self.package}_{op.name}_{form}"


def catalogue(names: Sequence[str], c_dir: Path | None = None) -> Subject:
    """The committed catalogue's kernels ``names`` (the C of ``c_dir`` if given).

    Raises:
        UserError: a name is not a kernel of the catalogue.
    """
    available = pipeline.default_operations()
    unknown = [x for x in names if x not in available]
    if unknown:
        raise UserError(f"unknown kernel {', '.join(unknown)}; the kernels: "
                        f"{', '.join(available)}")  # fmt: skip
    ops = tuple(available[x] for x in dict.fromkeys(names))
    counts = {op.name: pipeline.compile_operation(search(op)).paper for op in ops}
    where = f"`{c_dir}`" if c_dir is not None else "the installed (or checkout's) generated/c"
    return Subject(ops, counts, c_dir, cbatch.PACKAGE,
                   importlib.import_module("spatialkernels.batch"), {},
                   f"Kernels: the catalogue's, their C from {where}.")  # fmt: skip


@contextmanager
def from_spec(path: Path, names: Sequence[str] | None = None) -> Iterator[Subject]:
    """The operations of the spec file ``path`` (``names`` of them, or all), built
    with their C and Numba targets into a temporary folder, every form verified as
    ``spatialgen build`` verifies it, and the folder removed after the block.

    Raises:
        UserError: the spec is bad, a name is not one of its operations, or a form
            fails verification (:class:`spatialgen.errors.VerificationError`).
    """
    with tempfile.TemporaryDirectory(prefix="spatialgen-bench-spec-") as tmp:
        folder = Path(tmp) / "build"
        config = pipeline.BuildConfig(
            out=folder, targets=("numba", "c"), spec=path,
            ops=tuple(names) if names is not None else None, package=SPEC_PACKAGE,
        )  # fmt: skip
        built = pipeline.build(config)
        pipeline.write(built, config)
        ops = tuple(built.operations)  # the spec is run once: it is the user's code
        counts = {k.kernel.name: k.paper for k in built.kernels}
        with package_alias(folder, SPEC_PACKAGE) as alias:
            batch = importlib.import_module(f"{alias}.batch")
            references = {name: _reported(name, ref)
                          for name, ref in pipeline.references_of(ops).items()}  # fmt: skip
            yield Subject(ops, counts, folder / "c", SPEC_PACKAGE, batch, references,
                          f"Kernels: the operations of `{path}`, built for this run with "
                          "`spatialgen build`'s stages, every form verified before it was "
                          "timed; numpy: each operation's reference.")  # fmt: skip


def _reported(name: str, reference: Any) -> Any:
    """A spec's reference whose failure while timed is the user's, in one line (a
    UserError; MemoryError stays itself, the bench says how to give less)."""
    if not callable(reference):
        return reference

    def timed(*args: Any) -> Any:
        try:
            return reference(*args)
        except MemoryError:
            raise
        except Exception as exc:  # the user's code
            raise UserError(f"the reference of {name!r} raised {type(exc).__name__} at N = "
                            f"{len(args[0]):,}: {exc}") from exc  # fmt: skip

    return timed
