"""Command line: ``mislab run CONFIG``, ``mislab report RUN_DIR...``, ``mislab design CONFIG``.

``run`` dispatches on the config: a config with a top-level ``problem`` key is a 1-D lab
experiment (:mod:`mislab.lab1d`), one with a ``scene`` key a rendering experiment
(:mod:`mislab.experiments`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mislab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run an experiment from a YAML config")
    run.add_argument("config", type=Path)
    run.add_argument("--out", type=Path, default=None, help="run directory (default runs/<config name>)")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                     help="override a config value (YAML-parsed), e.g. --set seed=3")

    report = sub.add_parser("report", help="write a Markdown report from run directories")
    report.add_argument("runs", type=Path, nargs="+")
    report.add_argument("--out", type=Path, required=True)

    design = sub.add_parser("design", help="learn sampling techniques by autograd from a YAML config")
    design.add_argument("config", type=Path)
    design.add_argument("--out", type=Path, default=None)
    design.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from mislab.config import ConfigError, load_config

    try:
        if args.command == "run":
            raw = load_config(args.config, args.overrides)
            out = args.out or Path("runs") / args.config.stem
            if "design" in raw:
                raise ConfigError("config: key 'design': a technique-design config; run it with `mislab design`")
            if "problem" in raw:
                from mislab.lab1d import run_config
            elif "scene" in raw:
                from mislab.experiments import run_config
            else:
                hint = " (this looks like a scene block: put it under 'scene:')" if "type" in raw else ""
                raise ConfigError(f"config: needs a top-level 'problem' (1-D lab) or 'scene' (rendering) key{hint}")
            result = run_config(raw, out)
            print(f"run written to {out}" if result is None else str(result))
        elif args.command == "report":
            from mislab.report import write_report

            path = write_report(args.runs, args.out)
            print(f"report written to {path}")
        elif args.command == "design":
            raw = load_config(args.config, args.overrides)
            out = args.out or Path("runs") / ("design-" + args.config.stem)
            from mislab.design.run import run_config as run_design

            run_design(raw, out)
            print(f"design run written to {out}")
    except ConfigError as error:
        print(f"mislab: invalid config: {error}", file=sys.stderr)
        return 2
    return 0
