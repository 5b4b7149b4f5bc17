"""The paper's published figures, and the kernel that reproduces each of its rows.

The figures are a checked transcription (``data/paper.toml``) of Funda & Paul's
Sec. 4.4 table, the figures of their running text, and the Puma 560 table of
Sec. 5. This module is the one table of which kernel answers which row:
:data:`SUMMARY_KERNELS`, :data:`TEXT_KERNELS`, and the two stages of each
normalized operation, :data:`NORMALIZED_STAGES`.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import Any

# (the paper's operation, normalized, representation) -> kernel
SUMMARY_KERNELS: dict[tuple[str, bool, str], str] = {
    (op, norm, rep): f"{rep.lower()}_{verb}{'_normalized' if norm else ''}"
    for op, verb in (
        ("spatial_transform", "apply"),
        ("composition", "compose"),
        ("inverse", "inverse"),
    )
    for norm in (False, True)
    for rep in ("HT", "QV")
}
# figures of the running text -> (representation, kernel)
TEXT_KERNELS: dict[str, tuple[str, str]] = {
    "quaternion rotation of a vector, Eq. (20)": ("QV", "quat_rotate"),
    "quaternion multiplication, Eq. (6)": ("QV", "quat_mul"),
    "recover n = o x a of a stored transform": ("HT", "ht_to_mat34"),
    "rotational matrix normalization, five-step procedure": ("HT", "ht_normalize"),
    "quaternion normalization, Eq. (33)": ("QV", "quat_normalize"),
    "parallel quaternion composition (rotational part), Procedure 4": ("QV", "quat_mul"),
    "parallel rotational matrix normalization": ("HT", "ht_normalize"),
    "parallel quaternion normalization": ("QV", "quat_normalize"),
}

# A normalized operation is scheduled as its normalization and its operation run one
# after the other (Sec. 4.3.4): cycles add, processors take the larger. Apply and
# inverse normalize their operand first, compose normalizes its result.
NORMALIZED_STAGES: dict[str, tuple[str, str]] = {
    f"{rep}_{verb}_normalized": (
        (f"{rep}_{verb}", normalize) if verb == "compose" else (normalize, f"{rep}_{verb}")
    )
    for rep, normalize in (("ht", "ht_normalize"), ("qv", "quat_normalize"))
    for verb in ("apply", "compose", "inverse")
}


def paper_tables() -> dict[str, Any]:
    """The paper's figures, as shipped with the package."""
    text = resources.files("spatialgen.data").joinpath("paper.toml").read_text("utf-8")
    return tomllib.loads(text)


def paper_processors() -> dict[str, int]:
    """The processors the paper schedules each of its kernels on (Secs. 4.3, 4.4)."""
    tables = paper_tables()
    procs = {
        SUMMARY_KERNELS[(row["operation"], row["normalized"], rep)]: row[rep.lower()]["procs"]
        for row in tables["summary"]
        for rep in ("HT", "QV")
    }
    for row in tables["text"]:
        if "procs" in row:
            procs[TEXT_KERNELS[row["what"]][1]] = row["procs"]
    return procs
