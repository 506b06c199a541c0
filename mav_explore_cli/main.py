"""`mav-explore`: the user's command line: the demo, training, evaluation, bag tools and benchmarks."""
from __future__ import annotations

import argparse
import importlib
import sys

from mav_explore_ros.runtime import use_own_prefix

# Each subcommand and the module that defines it. Only the module of the command given is imported (some pull
# in torch, numba or rclpy, seconds on a loaded machine); `mav-explore --help` imports them all.
COMMAND_MODULES = {"bag": "bag", "bench": "bench", "compare": "compare", "demo": "demo", "evaluate": "evaluate",
                   "per-world": "evaluate", "launch": "launch", "ros": "ros", "train": "train",
                   "learning-curve": "train", "results": "results", "train-autoencoder": "train_autoencoder"}


class CommandParser(argparse.ArgumentParser):
    """A parser that takes options only as spelt (a typo or a shortened option must not start a run) and reports
    an option it does not know with its own usage: argparse leaves unknown options to the top parser, whose
    usage lists the commands, not the options of the command that was given."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **{"allow_abbrev": False, **kwargs})

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras


def main(argv: list[str] | None = None) -> int:
    use_own_prefix()
    argv = sys.argv[1:] if argv is None else argv
    parser = CommandParser(prog="mav-explore", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    chosen = [COMMAND_MODULES[argv[0]]] if argv and argv[0] in COMMAND_MODULES else COMMAND_MODULES.values()
    for module in dict.fromkeys(chosen):
        importlib.import_module(f"mav_explore_cli.{module}").add_parser(commands)
    args = parser.parse_args(argv)
    return int(args.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
