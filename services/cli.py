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
    "router": ("services.ops.router", "run the site's Zenoh router"),
    "config": ("services.config_cmd", "validate or show a site configuration"),
    "radar": ("services.radar.agent", "run a radar agent; 'radar analyze FILE.npz' for one dwell"),
    "detector": ("services.detector.cli", "train, export and evaluate the camera detector"),
    "camera": ("services.camera.agent", "run a camera agent; 'camera evaluate' scores it on a labelled video"),
    "fusion": ("services.fusion.service", "run the fusion service"),
    "eval": ("services.evaluation.command", "score a run against ground truth"),
    "sim": ("services.sim", "simulate: play or render a scenario, run the whole deployment, reproduce the paper"),
    "alerts": ("services.alerts_cli", "watch fused alerts live (table or JSON), with history replay; 'alerts ack'"),
    "zones": ("services.zones_cmd", "protected zones: 'zones check' draws them and lists sensor coverage"),
    "console": ("services.console.command", "serve the operator console: the live site map in a browser"),
    "notify": ("services.notify.service", "deliver the site's alerts out of the site: signed webhooks, MQTT"),
    "sapient": ("services.interop.sapient_cmd", "SAPIENT (BSI Flex 335 v2.0) bridges: 'sapient out' to a DMM, 'sapient in'"),
    "cot": ("services.interop.cot_out", "tracks and alerts as Cursor-on-Target XML to a TAK endpoint (UDP, TCP)"),
    "plots": ("services.interop.plots", "a plot-level radar's bridge: its UDP plot reports as radar detections"),
    "doctor": ("services.ops.doctor", "pre-flight: config, router, live agents, camera-radar calibration"),
    "certs": ("services.ops.certs", "make a site CA and mutual-TLS certificates (init/issue)"),
    "deploy": ("services.ops.acl", "generate deployment files: the router access control (deploy acl)"),
    "city": ("services.city.command", "city scale: 'city check' a city file; 'city shard|picture|router|feed'"),
}

# (command, subcommand) -> (module, one-line help): a tool under a service's command, with its own arguments.
NESTED: dict[tuple[str, str], tuple[str, str]] = {
    ("camera", "evaluate"): ("services.camera.evaluate",
                             "score the camera pipeline on a labelled video: AP50, recall, MOTA, IDF1, ID switches"),
    ("alerts", "ack"): ("services.alerts_ack", "acknowledge an alert (ALERT_ID --by NAME [--note T])"),
    ("eval", "zones"): ("services.evaluation.zones_command",
                        "zone events on the city scenarios against the truth: entries found, delay, false alerts"),
    ("console", "passwd"): ("services.console.passwd", "add or change a console account (viewer or operator)"),
    ("sapient", "out"): ("services.interop.sapient_out", "the site as a SAPIENT node towards a DMM over TCP"),
    ("sapient", "in"): ("services.interop.sapient_in",
                        "listen as a DMM for third-party SAPIENT sensor nodes; their detections into fusion"),
    ("city", "shard"): ("services.city.shard", "one fusion shard of a city: the cells it owns, handover"),
    ("city", "picture"): ("services.city.picture", "the city picture: all shards' tracks and alerts as one"),
    ("city", "router"): ("services.city.mesh", "a city router: the core, or a district's peered with the core"),
    ("city", "feed"): ("services.city.feed", "every sensor of a city at detection level (synthetic) on Zenoh"),
    ("sim", "city"): ("services.city.sim_city", "run a city (routers, shards, picture, sensors) and report"),
}


def build_parser() -> argparse.ArgumentParser:
    from common.version import package_version

    p = argparse.ArgumentParser(prog="uavfuse", description="Camera + radar UAV identification over Zenoh.")
    p.add_argument("--version", "-V", action="version", version=f"uavfuse {package_version()}")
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
    if len(argv) > 1 and (name, argv[1]) in NESTED:
        module_name, help_text = NESTED[(name, argv[1])]
        prog, rest, epilog = f"uavfuse {name} {argv[1]}", argv[2:], None
    else:
        (module_name, help_text), prog, rest = COMMANDS[name], f"uavfuse {name}", argv[1:]
        epilog = " ".join(f"'uavfuse {n} {sub} --help': {h}." for (n, sub), (_m, h) in NESTED.items() if n == name)
    module = importlib.import_module(module_name)
    sp = argparse.ArgumentParser(prog=prog, description=help_text, epilog=epilog or None)
    module.add_arguments(sp)
    args = sp.parse_args(rest)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
