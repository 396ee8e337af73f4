"""``uavfuse config validate FILE``: report every problem with its field path.

Every problem in one pass (field errors, duplicate ids and unknown rooftops together, see
:mod:`common.config_checks`), each named by the ids of the items on its path and by its
dotted form: ``cameras[west-cam2].hfov_deg (cameras.1.hfov_deg): ...``.
"""

from __future__ import annotations

import argparse
import json
import sys

from common import exitcodes
from common.config import ConfigError, load_site, load_toml
from common.config_checks import named_path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["validate", "show"])
    p.add_argument("file", help="site configuration TOML")


def run(args: argparse.Namespace) -> int:
    try:
        site = load_site(args.file)
    except ConfigError as err:
        print(f"{err.source}: INVALID ({len(err.problems)} problem(s))", file=sys.stderr)
        try:
            data = load_toml(args.file)
        except ConfigError:
            data = None  # not TOML at all: the one problem says so
        for path, reason in err.problems:
            named = named_path(data, path)
            print(f"  {named}{f' ({path})' if named != path else ''}: {reason}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    if args.action == "show":
        print(json.dumps(site.model_dump(mode="json"), indent=2))
    else:
        print(f"{args.file}: OK (site {site.site.name!r}: {len(site.rooftops)} rooftops, "
              f"{len(site.cameras)} cameras, {len(site.radars)} radars)")
    return exitcodes.OK
