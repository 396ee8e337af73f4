"""The ``uavfuse`` console entry point: one subcommand per service or tool.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int`` (an exit code from :mod:`common.exitcodes`). Modules are imported
only when their subcommand runs, so ``uavfuse --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common.exitcodes import FAILURE

# name -> (module, one-line help). Add a line here to add a subcommand.
COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("services.router", "run the site's Zenoh router"),
    "config": ("services.config_cmd", "validate or show a site configuration"),
    "radar": ("services.radar.agent", "run a radar agent; 'radar analyze FILE.npz' for one dwell"),
    "detector": ("services.detector.cli", "train, export and evaluate the camera detector"),
    "camera": ("services.camera.agent", "run a camera agent"),
    "fusion": ("services.fusion.service", "run the fusion service"),
    "eval": ("services.evaluation.command", "score a run against ground truth"),
    "sim": ("services.sim", "simulate: play or render a scenario, run the whole deployment, reproduce the paper"),
    "alerts": ("services.alerts_cli", "watch fused alerts live (table or JSON), with history replay"),
    "doctor": ("services.doctor", "pre-flight: config, router, live agents, camera-radar calibration"),
    "certs": ("services.certs", "make a site CA and mutual-TLS certificates (init/issue)"),
    "deploy": ("services.acl", "generate deployment files: the router access control (deploy acl)"),
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavfuse", description="Camera + radar UAV identification over Zenoh.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, description=help_text)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    # first pass: find the subcommand, then let its module add its own arguments
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return FAILURE if argv else 0
    name = argv[0]
    module = importlib.import_module(COMMANDS[name][0])
    sp = argparse.ArgumentParser(prog=f"uavfuse {name}", description=COMMANDS[name][1])
    module.add_arguments(sp)
    args = sp.parse_args(argv[1:])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
