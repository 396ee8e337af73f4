"""``uavfuse sim paper``: the paper's three scenarios, Tables 1-3."""

from __future__ import annotations

import argparse


def add_paper_arguments(p: argparse.ArgumentParser) -> None:
    pass


def run_paper(args: argparse.Namespace) -> int:
    raise NotImplementedError
