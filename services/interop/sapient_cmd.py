"""``uavfuse sapient``: the SAPIENT bridges' parent command (``sapient out``, ``sapient in``)."""

from __future__ import annotations

import argparse
import sys

from common import exitcodes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("direction", nargs="?", choices=["out", "in"], help="out: the site towards a DMM; in: a DMM for "
                   "third-party sensor nodes")


def run(args: argparse.Namespace) -> int:
    print("uavfuse sapient: give 'out' (the site as a SAPIENT node towards a DMM) or 'in' (listen as a DMM for "
          "third-party SAPIENT sensor nodes); 'uavfuse sapient out --help'", file=sys.stderr)
    return exitcodes.BAD_CONFIG
