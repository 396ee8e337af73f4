"""``uavfuse sim``: the simulated deployment.

Subcommands::

    uavfuse sim play SCENARIO [--speed X] [--truth FILE]     publish every sensor's raw stream on Zenoh
    uavfuse sim render SCENARIO --out DIR [--labels yolo|coco]   frames, labels, dwells and truth to disk
    uavfuse sim run SCENARIO [--rooftops N] [--speed X] [--report DIR]   the whole system, supervised
    uavfuse sim paper [--report DIR]                         the paper's three scenarios -> Tables 1-3
"""

from __future__ import annotations

import argparse
import importlib

__all__ = ["add_arguments", "run"]

_SUB = {
    "play": ("services.sim.play", "publish a scenario's camera frames and radar dwells on Zenoh in real time"),
    "render": ("services.sim.play", "write a scenario's frames, labels, dwells and truth to a folder"),
    "run": ("services.sim.run_cmd", "run router, agents, fusion and playback as separate processes; summarise"),
    "paper": ("services.sim.paper", "run the paper's three scenarios and print Tables 1-3 beside the paper's"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    for name, (module, help_text) in _SUB.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        mod = importlib.import_module(module)
        getattr(mod, f"add_{name}_arguments")(sp)
        sp.set_defaults(_sim_handler=(module, f"run_{name}"))


def run(args: argparse.Namespace) -> int:
    module, fn = args._sim_handler
    return int(getattr(importlib.import_module(module), fn)(args) or 0)
