"""``spatialgen drift``: run the drift study, print it, and draw it."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from spatialgen.cli import add_plot_option, seed
from spatialgen.errors import UserError
from spatialgen.gantt import check_plot_path
from spatialgen.progress import stage

if TYPE_CHECKING:
    from spatialgen.drift.study import Study


# A bound on a typing slip: the time is linear in the steps (1e8 took 194 s on a 2-core
# Zen 3), so 1e9 is about half an hour and 1e14 would be years.
MAX_STEPS = 10**9


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="spatialgen drift",
        description="How often to renormalize: chains of HT and QV compositions (and a 3x3 "
        "control) in float64 and float32, renormalized every k steps or never, against "
        "the exact result. Prints the policy table, the counts and the measured figures.",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="steps per chain, 10 to 10^9 (default 1000000; 100000 with --quick)",
    )
    p.add_argument("--quick", action="store_true", help="the reduced study (100000 steps)")
    p.add_argument("--seed", type=seed, default=13, help="seed of the random steps")
    add_plot_option(p, "--out", "the defect against steps")
    published = p.add_mutually_exclusive_group()
    published.add_argument(
        "--check", action="store_true",
        help="run the full study and compare it with the section and plot the report "
        "publishes (spatialgen/data/drift.md, drift.svg); exit 1 with a diff if they differ",
    )  # fmt: skip
    published.add_argument(
        "--update", action="store_true",
        help="run the full study and rewrite the section and plot the report publishes "
        "(then `spatialgen build` copies them into generated/)",
    )  # fmt: skip
    return p


def _published(study: Study, update: bool) -> int:
    """Compare the study with the published section and plot, or rewrite them."""
    from spatialgen.drift import published

    if update:
        for path in published.update(study):
            print(f"wrote {path}")
        return 0
    diff = published.differences(study)
    if diff:
        sys.stdout.writelines(diff)
        print("the published drift study is stale: run `spatialgen drift --update`")
        return 1
    print("the published drift study is current")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study; print the section and the measured figures; 0 on success.

    Raises:
        UserError: a bad flag value or plot path (the caller prints it, exit 2).
    """
    # imported here: `--help` should not wait for numba
    from spatialgen.drift.render import render_markdown, render_measured, write_plot
    from spatialgen.drift.study import QUICK, StudyConfig, run_study

    args = _parser().parse_args(argv)
    if args.out is not None:
        check_plot_path(args.out)
    if (args.check or args.update) and (args.quick or args.steps is not None or args.seed != 13):
        raise UserError(
            "--check and --update run the published study: no --quick, --steps or --seed"
        )
    base = QUICK if args.quick else StudyConfig()
    if args.steps is not None and not 10 <= args.steps <= MAX_STEPS:
        raise UserError(f"--steps {args.steps}: give from 10 to {MAX_STEPS:,} steps per chain "
                        "(10^8 took about 3 minutes on a 2-core Zen 3)")  # fmt: skip
    config = replace(base, steps=args.steps or base.steps, seed=args.seed)
    started = time.perf_counter()
    with stage(f"drift study, {config.steps:,} steps per chain"):
        study = run_study(config)
    elapsed = time.perf_counter() - started
    if args.check or args.update:
        return _published(study, args.update)
    sys.stdout.write(render_markdown(study) + "\n" + render_measured(study))
    print(f"({config.steps:,} steps per chain, {len(study.series)} chains, {elapsed:.1f} s)")
    if args.out is not None:
        try:
            write_plot(study, args.out)
        except OSError as exc:
            raise UserError(f"cannot write {args.out}: {exc.strerror}") from exc
        print(f"plot -> {args.out}")
    return 0
