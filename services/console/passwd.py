"""``uavfuse console passwd``: add or change an operator account in the console's accounts file.

The password is read from the terminal (twice), or from stdin when piped (one line), never
from the command line. Exit codes: 0 written, 2 bad name, role, password or file.
"""

from __future__ import annotations

import argparse
import getpass
import sys

from common import exitcodes
from services.console.auth import ROLES, AccountsError, set_account

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--accounts", required=True, metavar="FILE", help="accounts file (created 0600 if missing)")
    p.add_argument("--user", required=True, help="account name")
    p.add_argument("--role", default="viewer", choices=ROLES, help="viewer (default) or operator (acknowledges)")


def run(args: argparse.Namespace) -> int:
    if sys.stdin.isatty():
        pw = getpass.getpass(f"password for {args.user}: ")
        if getpass.getpass("again: ") != pw:
            print("uavfuse console passwd: the passwords differ", file=sys.stderr)
            return exitcodes.BAD_CONFIG
    else:
        pw = sys.stdin.readline().rstrip("\n")
    try:
        set_account(args.accounts, args.user, args.role, pw)
    except AccountsError as err:
        print(f"uavfuse console passwd: {err}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    print(f"{args.user} ({args.role}) written to {args.accounts}")
    return exitcodes.OK
