"""palletrack command line: one entry point with subcommands.

Each command parses its arguments, loads the config, builds the pipeline, runs it and
reports. Heavy imports happen inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, help="YAML file layered on the built-in defaults")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override one config value (YAML syntax), repeatable: --set controller.tilt_threshold_deg=0.3",
    )


def _load(args):
    from .config import load_config

    return load_config(args.config, args.overrides)


def cmd_config(args) -> int:
    from .config import config_to_yaml

    sys.stdout.write(config_to_yaml(_load(args)))
    return 0


def cmd_kinematics(args) -> int:
    from .kinematics.report import kinematics_report

    cfg = _load(args)
    report = kinematics_report(cfg)
    print(report.to_text())
    return 0 if report.ok else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="palletrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("config", help="print the effective config (defaults + file + overrides)")
    _add_config_args(p)
    p.set_defaults(func=cmd_config)

    p = sub.add_parser("kinematics", help="kinematics self-check: camera, fork and pallet poses over the lift range")
    _add_config_args(p)
    p.set_defaults(func=cmd_kinematics)

    p = sub.add_parser("demo", help="the main job (for now: the kinematics self-check)")
    _add_config_args(p)
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.set_defaults(func=cmd_kinematics)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"palletrack: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
