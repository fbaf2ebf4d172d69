"""``python -m s23dr.data {inspect,download}``: check a source, or fetch one split of a hub repo.

    python -m s23dr.data inspect SOURCE [--split S] [--n 3]      # exit 1 if a sample is not understood
    python -m s23dr.data download OWNER/NAME --split S --out DIR [--revision R]
"""
from __future__ import annotations

import argparse
import logging
import sys

from . import DataError, add_members_arg

log = logging.getLogger("s23dr.data")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m s23dr.data", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    ins = sub.add_parser("inspect", help="what each member of the first samples became")
    ins.add_argument("source", help="shard folder/glob, competition folder or hub dataset id")
    ins.add_argument("--split", help="split to read (required where the source has several)")
    ins.add_argument("--revision", help="hub branch, tag or commit")
    ins.add_argument("--n", type=int, default=3, help="samples to inspect (default 3)")
    add_members_arg(ins)
    dl = sub.add_parser("download", help="one split of a hub dataset to a local folder")
    dl.add_argument("repo_id", help="hub dataset id OWNER/NAME")
    dl.add_argument("--split", help="split to fetch (required where the repo has several)")
    dl.add_argument("--out", required=True, help="local folder (then: --data OUT)")
    dl.add_argument("--revision", help="hub branch, tag or commit")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING if args.command == "inspect"
                        else logging.INFO, stream=sys.stderr, format="%(levelname).1s %(name)s: %(message)s")
    try:
        if args.command == "download":
            from .download import download

            download(args.repo_id, args.split, args.out, args.revision)
            return 0
        from .inspect import inspect_source, summary_line

        reports = inspect_source(args.source, args.split, args.n, args.revision)
    except DataError as exc:
        log.error("%s", exc)
        return 2
    for rep in reports:
        sys.stdout.write("\n".join(rep.lines) + "\n\n")
    if not reports:
        log.error("%s has no samples", args.source)
        return 1
    sys.stdout.write(summary_line(reports) + "\n")
    return 0 if all(r.ok for r in reports) else 1


if __name__ == "__main__":
    sys.exit(main())
