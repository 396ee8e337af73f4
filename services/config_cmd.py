"""``uavfuse config validate FILE``: report every problem with its field path."""

from __future__ import annotations

import argparse
import json
import sys

from common import exitcodes
from common.config import ConfigError, load_site


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["validate", "show"])
    p.add_argument("file", help="site configuration TOML")


def run(args: argparse.Namespace) -> int:
    try:
        site = load_site(args.file)
    except ConfigError as err:
        print(f"{err.source}: INVALID ({len(err.problems)} problem(s))", file=sys.stderr)
        for path, reason in err.problems:
            print(f"  {path}: {reason}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    if args.action == "show":
        print(json.dumps(site.model_dump(mode="json"), indent=2))
    else:
        print(f"{args.file}: OK (site {site.site.name!r}: {len(site.rooftops)} rooftops, "
              f"{len(site.cameras)} cameras, {len(site.radars)} radars)")
    return exitcodes.OK
