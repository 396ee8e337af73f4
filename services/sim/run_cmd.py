"""``uavfuse sim run``: the whole deployment as separate processes, then a summary."""

from __future__ import annotations

import argparse


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario")


def run_run(args: argparse.Namespace) -> int:
    raise NotImplementedError
