"""``hil key new FILE``: a pairing key for a launcher and its nodes (:mod:`hil.lifecycle.session`)."""

from __future__ import annotations

import sys

HELP = "make a pairing key that a launcher and its nodes prove they hold (docs/deploy.md)"


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="key_command", metavar="new")
    new = sub.add_parser("new", help="write a new pairing key to FILE, readable by its owner only")
    new.add_argument("file", metavar="FILE")
    new.add_argument("--force", action="store_true", help="replace FILE if it exists")


def main(args) -> int:
    from hil.lifecycle.session import new_key

    if args.key_command != "new":
        print("error: hil key: expected `hil key new FILE`", file=sys.stderr)
        return 2
    try:
        path = new_key(args.file, force=args.force)
    except FileExistsError:
        print(f"error: {args.file!r} exists; choose another file, or --force to replace it (its nodes then need the new key)",
              file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {args.file!r}: cannot write it ({exc.strerror})", file=sys.stderr)
        return 2
    print(f"pairing key written to {path} (mode 600); copy it to each node's host over a channel you trust")
    return 0
