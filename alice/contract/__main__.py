"""``python -m alice.contract --check | --write``: the contract against the models.

``--check`` (the default) prints what differs and exits 1 if anything does; ``--write``
regenerates ``alice/contract/v<N>/*.json`` and the field tables of docs/OPERATIONS.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from alice.contract import CONTRACT_DIR
from alice.contract.build import DOCS, differences, write


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m alice.contract", description=__doc__)
    action = parser.add_mutually_exclusive_group()
    action.add_argument("--check", action="store_true", help="exit 1 if anything differs")
    action.add_argument("--write", action="store_true", help="regenerate files and tables")
    parser.add_argument("--root", type=Path, default=CONTRACT_DIR, help=argparse.SUPPRESS)
    parser.add_argument("--docs", type=Path, default=DOCS, help="the OPERATIONS.md to check")
    args = parser.parse_args(argv)
    if args.write:
        changed, left = write(args.root, args.docs)
        for line in changed:
            print(f"wrote {line}")
        for line in left:
            print(line, file=sys.stderr)
        return 1 if left else 0
    problems = differences(args.root, args.docs)
    for line in problems:
        print(line, file=sys.stderr)
    if problems:
        print("the contract differs from the models: run python -m alice.contract --write")
        return 1
    print("contract in step with the models")
    return 0


if __name__ == "__main__":
    sys.exit(main())
