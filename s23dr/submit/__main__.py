"""``python -m s23dr.submit {build,check,push}`` (see ``s23dr/submit/__init__.py``)."""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger("s23dr.submit")


def _build(args: argparse.Namespace) -> int:
    from .build import build

    platforms = tuple(args.platform) if args.platform else None
    built = build(args.out, args.weights, wheels=args.wheels, python_version=args.python_version,
                  platforms=platforms, synthetic=args.synthetic, force=args.force, members=args.members)
    print(f"{built.out}: {len(built.files)} files, {built.size / 1e6:.1f} MB"
          + (f" ({len(built.wheels)} wheels)" if built.wheels else "")
          + ("; weights: synthetic-trained" if built.synthetic else ""))
    if built.proof:
        print(f"wheels {built.proof}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from .check import CheckConfig, check

    cfg = CheckConfig(variant=args.variant, time_limit=args.time_limit, python=args.python, bare=args.bare,
                      limit=args.limit, split=args.split, private_fraction=args.private_fraction,
                      workdir=args.workdir, guard=args.guard, image=args.image)
    report = check(args.dir, args.data, cfg)
    print(report.text())
    return 0 if report.ok else 1


def _push(args: argparse.Namespace) -> int:
    from .push import push

    pushed = push(args.dir, args.repo, private=args.private, revision=args.revision, message=args.message)
    print(f"commit {pushed.commit} on {pushed.revision}: {pushed.commit_url}")
    print(f"model repo: {pushed.repo_url}")
    if pushed.revision == "main":
        print("the leaderboard runs main as it is when the submission is evaluated: do not push to it again "
              "until that evaluation is done")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m s23dr.submit", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build", help="write the lean submission repo")
    b.add_argument("--out", type=Path, required=True, help="the repo folder to write")
    b.add_argument("--weights", type=Path, default=None, help="the entry's weights folder (default: weights/)")
    b.add_argument("--wheels", action="store_true", help="add packages/ with the wheels of every runtime "
                                                         "dependency but torch")
    b.add_argument("--python-version", help="the target interpreter of the wheels, e.g. 3.10 (the leaderboard "
                                            "image's; default: this interpreter's)")
    b.add_argument("--platform", action="append", help="a pip platform tag of the target (repeatable; default on "
                                                      "Linux: the tags of the image's glibc 2.35)")
    b.add_argument("--synthetic", action=argparse.BooleanOptionalAction, default=None,
                   help="say in the model card that the weights are synthetic-trained (default: known for the "
                        "shipped weights and synth: recipes)")
    b.add_argument("--members", metavar="NAME=FIELD[:UNIT],...", help="the test data's member names, where they "
                                                                    "need mapping (see `python -m s23dr.data inspect`): "
                                                                    "kept in weights/entry.json for script.py")
    b.add_argument("--force", action="store_true", help="replace --out if it holds files")
    b.set_defaults(run=_build)

    c = sub.add_parser("check", help="rehearse the leaderboard's run of a submission repo")
    c.add_argument("dir", type=Path, help="the submission repo (s23dr.submit build --out)")
    c.add_argument("--data", required=True, help="samples to lay out as /tmp/data (any source s23dr reads; "
                                                 "with GT, the report scores them)")
    c.add_argument("--split", help="split of --data")
    from ..data import add_members_arg

    add_members_arg(c)  # how --data is read here; the repo's own entry.json says how script.py reads it
    c.add_argument("--limit", type=int, help="use only the first N samples")
    c.add_argument("--variant", choices=("2025", "2026"), default="2025",
                   help="the competition's params.json: 2025 writes submission.parquet, 2026 submission.json")
    c.add_argument("--time-limit", type=float, default=600.0, help="seconds before the run is killed "
                                                                   "(default 600; the competition's is 7200)")
    c.add_argument("--python", help="the interpreter that runs script.py (default: this one)")
    c.add_argument("--bare", action="store_true", help="run it in a fresh environment laid out as --image (its base "
                                                       "made once and cached)")
    c.add_argument("--image", choices=("runner", "minimal", "lean"), default="runner",
                   help="with --bare: runner (default) = the leaderboard runner's image as "
                        "s23dr/submit/runner_image.txt lists it (Python 3.10, torch 2.4.0, numpy<2, pandas 2.2.2, "
                        "huggingface_hub 0.24.6, ...); minimal = its interpreter and pip only; lean = this "
                        "checkout's torch with numpy, pandas, pyarrow, pillow, huggingface_hub over --python")
    c.add_argument("--private-fraction", type=float, default=0.5, help="share of the samples in the private "
                                                                       "shards (default 0.5)")
    c.add_argument("--guard", choices=("auto", "seccomp", "shim", "python"), default="auto",
                   help="how the network is refused: the runner's seccomp filter, an LD_PRELOAD shim on connect() "
                        "(built with cc), a Python-level guard, or auto (default: the strongest that works here)")
    c.add_argument("--workdir", type=Path, help="where the rehearsal's folders go (default: a temporary folder, "
                                                "kept when the check fails)")
    c.set_defaults(run=_check)

    u = sub.add_parser("push", help="create the model repo on the hub and upload the submission repo")
    u.add_argument("dir", type=Path, help="the submission repo")
    u.add_argument("--repo", required=True, help="OWNER/NAME of the model repo")
    u.add_argument("--private", action="store_true", help="create it private")
    u.add_argument("--revision", help="branch to commit to (default: main)")
    u.add_argument("--message", help="commit message")
    u.set_defaults(run=_push)

    args = p.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S")
    from ..data import DataError
    from .build import REPO, BuildError
    from .check import CheckError
    from .push import PushError
    from .wheels import WheelError

    if getattr(args, "weights", "unset") is None:
        args.weights = REPO / "weights"
    try:
        return args.run(args)
    except (BuildError, WheelError, CheckError, PushError, DataError) as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":
    sys.exit(main())
