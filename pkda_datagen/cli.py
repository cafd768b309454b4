"""Command line: ``pkda-datagen MANIFEST [--out DIR]`` (argument parsing only).

Examples::

    pkda-datagen manifests/quickstart.yaml
    pkda-datagen my_manifest.yaml --out /data/pkda_run --no-progress
"""

from __future__ import annotations

import argparse
import sys

from pkda_datagen.errors import PkdaError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pkda-datagen",
        description="Transfer human hand-object demonstrations to robot hands (PKDA) and write LeRobot datasets.",
    )
    parser.add_argument("manifest", help="manifest YAML (see manifests/quickstart.yaml)")
    parser.add_argument("--out", default=None, help="output folder (default: the manifest's 'output')")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from pkda_datagen.manifest import load_manifest
    from pkda_datagen.runner import format_table, run_manifest

    try:
        manifest = load_manifest(args.manifest, args.out)
    except PkdaError as exc:
        print(f"pkda-datagen: {exc}", file=sys.stderr)
        return 2
    for bad in manifest.invalid:
        for problem in bad.problems:
            print(f"pkda-datagen: invalid entry: {problem}", file=sys.stderr)
    try:
        report = run_manifest(manifest, progress=not args.no_progress)
    except KeyboardInterrupt:
        print("pkda-datagen: interrupted; finished entries and their datasets are saved", file=sys.stderr)
        return 130
    print(format_table(report.results))
    for path in report.datasets:
        print(f"dataset: {path}")
    print(f"summary: {report.summary_path}")
    if report.failed:
        print(f"pkda-datagen: {len(report.failed)} of {len(report.results)} entries failed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
