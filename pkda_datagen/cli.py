"""Command line (argument parsing only).

Examples::

    pkda-datagen manifests/quickstart.yaml
    pkda-datagen big.yaml --workers 2 --out /data/run1
    pkda-datagen big.yaml --executor ray --address auto      # an existing Ray cluster
    pkda-datagen big.yaml --only mug_drink3 cup_pour1 --dry-run
    pkda-datagen big.yaml --retry-failed
    pkda-datagen big.yaml --wait          # another run writes the same output: wait for it
    pkda-datagen report /data/run1
    pkda-datagen check-hand hands/leap.yaml
    pkda-datagen make-demo --keypoints hand.npy --object-pose pose.npy --quat-order xyzw \
        --mesh bottle.obj --fps 30 --licence CC-BY-4.0 --out bottle.npz
"""

from __future__ import annotations

import argparse
import gc
import sys

from pkda_datagen.errors import PkdaError
from pkda_datagen.output_lock import OutputLocked

EXIT_OUTPUT_LOCKED = (
    75  # sysexits' EX_TEMPFAIL: nothing is wrong with the manifest; try again later
)


def build_run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pkda-datagen",
        description="Transfer human hand-object demonstrations to robot hands (PKDA) and write LeRobot datasets. "
        "Other commands: 'pkda-datagen report OUT', 'pkda-datagen check-hand HAND.yaml', "
        "'pkda-datagen make-demo --help'.",
    )
    p.add_argument("manifest", help="manifest YAML (see manifests/quickstart.yaml)")
    p.add_argument("--out", default=None, help="output folder (default: the manifest's 'output')")
    p.add_argument("--workers", type=int, default=1, help="entries run in parallel (default 1)")
    p.add_argument(
        "--executor", choices=("local", "ray"), default="local", help="local processes or Ray tasks"
    )
    p.add_argument(
        "--address", default=None, help="Ray cluster address for --executor ray (e.g. auto)"
    )
    p.add_argument("--only", nargs="+", metavar="ID", help="run only these entry ids")
    p.add_argument("--limit", type=int, default=None, help="run only the first N entries")
    p.add_argument(
        "--dry-run", action="store_true", help="validate, resolve inputs and hands, print the plan"
    )
    p.add_argument(
        "--retry-failed", action="store_true", help="re-run only the entries that failed before"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--wait",
        action="store_true",
        help="when another run is writing the same output, wait for it instead of stopping",
    )
    return p


def build_report_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pkda-datagen report", description="Re-print a run's summary from its artifacts."
    )
    p.add_argument("out", help="the output folder of a run")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "check-hand":
        from pkda_datagen.check_hand import main as check_hand_main

        paths = argv[1:]
        if not paths:
            print("usage: pkda-datagen check-hand hands/NAME.yaml [...]", file=sys.stderr)
            return 2
        return check_hand_main(paths)
    if argv and argv[0] == "make-demo":
        from pkda_datagen.make_demo import main as make_demo_main

        return make_demo_main(argv[1:])
    if argv and argv[0] == "report":
        from pathlib import Path

        from pkda_datagen.report import print_report

        return print_report(Path(build_report_parser().parse_args(argv[1:]).out))
    args = build_run_parser().parse_args(argv)
    if args.workers < 1:
        print("pkda-datagen: --workers must be at least 1", file=sys.stderr)
        return 2
    from pkda_datagen.manifest import load_manifest
    from pkda_datagen.runner import RunOptions, format_report, run_manifest

    try:
        manifest = load_manifest(args.manifest, args.out)
        for bad in manifest.invalid:
            for problem in bad.problems:
                print(f"pkda-datagen: invalid entry: {problem}", file=sys.stderr)
        options = RunOptions(
            workers=args.workers,
            executor=args.executor,
            address=args.address,
            only=args.only,
            limit=args.limit,
            dry_run=args.dry_run,
            retry_failed=args.retry_failed,
            progress=not args.no_progress,
            wait_for_lock=args.wait,
        )
        report = run_manifest(manifest, options)
    except OutputLocked as exc:
        print(f"pkda-datagen: {exc}", file=sys.stderr)
        return EXIT_OUTPUT_LOCKED
    except PkdaError as exc:
        print(f"pkda-datagen: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "pkda-datagen: interrupted; finished entries and their datasets are saved",
            file=sys.stderr,
        )
        return 130
    if report.dry_run:
        return 1 if manifest.invalid else 0
    print(format_report(report))
    for path in report.datasets:
        print(f"dataset: {path}")
    print(f"summary: {report.summary_path}")
    for problem in report.problems:
        print(f"pkda-datagen: export: {problem}", file=sys.stderr)
    if report.failed or report.problems:
        if report.failed:
            print(
                f"pkda-datagen: {len(report.failed)} of {len(report.rows)} entries failed",
                file=sys.stderr,
            )
        return 1
    return 0


def console_main() -> int:
    """The ``pkda-datagen`` command: :func:`main`, then a quick exit of the interpreter.

    Once LeRobot (torch, ``datasets``) is loaded, the interpreter's own exit took 1.1-1.6 s here,
    most of it in the garbage collections of its finalisation, which walk the hundreds of thousands
    of objects those libraries keep (``docs/runner.md``). By then every dataset and artifact is
    written and closed. One collection now (0.2 s; it still finalises any garbage) and then
    ``gc.freeze()`` leave the finalisation nothing to walk: the exit takes about 0.3 s. Exit
    handlers still run. Only the command does this; :func:`main` called in a process that goes
    on (tests, notebooks) leaves the collector as it is.
    """
    code = main()
    gc.collect()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(console_main())
