"""Torch's thread count on the command line: chosen on every torch path, said, one unless told otherwise.

A batch-1 decision with torch's default threads took 9-100 ms instead of 1 ms with any other work on the machine
(DESIGN.md, "Speed rules"): one thread is the default, `--threads` the way to ask for more.
"""
from __future__ import annotations

import argparse


def _thread_count(text: str) -> int:
    count = int(text)
    if count < 1:
        raise argparse.ArgumentTypeError(f"{count} threads: at least 1")
    return count


def add_threads_option(parser: argparse.ArgumentParser, used_by: str) -> None:
    parser.add_argument("--threads", type=_thread_count, default=1, metavar="N",
                        help=f"torch threads {used_by} (default: 1: a batch-1 decision is fastest on one thread "
                             "when anything else runs on the machine)")


def use_threads(threads: int, command: str) -> None:
    """Set torch's (intra-op) threads and say so."""
    import torch  # why here: only the commands that use torch pay for importing it
    torch.set_num_threads(threads)
    print(f"{command}: torch uses {threads} thread{'' if threads == 1 else 's'} (--threads)")
