"""`escort-robot config check`: print the merged configuration or every error."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import yaml

from escort_robot.config_load import ConfigError, config_as_dict, load_config


def register(sub: Any) -> None:
    parser = sub.add_parser("config", help="inspect and validate configuration")
    csub = parser.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True
    check = csub.add_parser(
        "check", help="merge defaults + venue + robot, validate, print the result"
    )
    check.add_argument("--venue", help="venue name (config/venues/NAME.yaml) or path")
    check.add_argument("--robot", help="robot name (config/robots/NAME.yaml) or path")
    check.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(venue=args.venue, robot=args.robot)
    except ConfigError as exc:
        if args.json:
            issues = [
                {"file": i.file, "key": i.key, "value": _jsonable(i.value), "problem": i.problem}
                for i in exc.issues
            ]
            print(json.dumps({"ok": False, "errors": issues}, indent=2))
        else:
            print(f"configuration invalid ({len(exc.issues)} problem(s)):", file=sys.stderr)
            for line in exc.lines():
                print(f"  {line}", file=sys.stderr)
        return 2
    data = config_as_dict(cfg)
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(yaml.safe_dump(data, sort_keys=False), end="")
    return 0


def _jsonable(value: Any) -> Any:
    try:
        json.dumps(value)
        return value
    except TypeError:
        return repr(value)
