"""`mav-explore`: the user's command line: the demo, training, evaluation, bag tools and benchmarks."""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    from mav_explore_ros.runtime import use_own_prefix
    use_own_prefix()
    parser = argparse.ArgumentParser(prog="mav-explore", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    from mav_explore_cli import bag, bench, compare, demo, evaluate, launch, ros, train, train_autoencoder
    for command in (bag, bench, compare, demo, evaluate, launch, ros, train, train_autoencoder):
        command.add_parser(commands)
    args = parser.parse_args(argv)
    return int(args.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
