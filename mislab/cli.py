"""Command line: ``mislab run CONFIG``, ``mislab sweep CONFIG --grid KEY=V1,V2 ...``,
``mislab report RUN_DIR...|SWEEP_DIR``, ``mislab design CONFIG``, ``mislab list [TOPIC] [--json]``.

``sweep`` runs many configs from one (:mod:`mislab.sweep`): a grid / zip of overrides, each run in
its own folder under ``--out``, on a local process pool or a Dask cluster; rerunning resumes.

``run`` dispatches on the config: a config with a top-level ``problem`` key is a 1-D lab
experiment (:mod:`mislab.lab1d`), one with a ``scene`` key a rendering experiment
(:mod:`mislab.experiments`).

Run folders are all or nothing (:mod:`mislab.runs`): a non-empty ``--out`` is refused unless
``--overwrite`` (replace it once the new run is complete) or ``--resume`` (keep a complete run of
the same config, redo an incomplete one). Errors are one line on stderr with exit code 2; an
interrupt (SIGINT, SIGTERM) leaves ``--out`` as it was and exits with 130 / 143.

``list`` prints every registered weighting method, technique and scene with its options, defaults,
constraints and docs (:mod:`mislab.listing`), after loading the installed plugins
(:mod:`mislab.plugins`); ``--plugin MODULE`` imports more first (what a config's ``plugins:`` would).
"""

from __future__ import annotations

import argparse
import logging
import signal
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
    _folder_options(run)

    sweep = sub.add_parser("sweep", help="many runs from one config: a grid (and zip) of overrides, on a local "
                           "process pool or a Dask cluster; rerun to resume")
    sweep.add_argument("config", type=Path)
    sweep.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                       help="sweep KEY over the values (every combination with the other --grid keys); repeatable")
    sweep.add_argument("--zip", dest="zipped", action="append", default=[], metavar="KEY=V1,V2,...",
                       help="keys swept together (the i-th values in one run; same count for every --zip key)")
    sweep.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                       help="override a config value for every run")
    sweep.add_argument("--out", type=Path, default=None, help="sweep folder (default: the sweep block's out, "
                       "else runs/sweep-<config name>)")
    sweep.add_argument("--engine", choices=["local", "dask"], default=None,
                       help="local: a process pool (default); dask: a Dask scheduler (--address) or a LocalCluster")
    sweep.add_argument("--workers", type=int, default=None, help="worker processes (default 2; local pool or "
                       "LocalCluster)")
    sweep.add_argument("--address", default=None, help="address of a running Dask scheduler, e.g. "
                       "tls://head-node:8786 (engine dask)")
    sweep.add_argument("--tls-ca-file", default=None, help="TLS to the scheduler: the CA certificate (with --tls-cert, "
                       "--tls-key)")
    sweep.add_argument("--tls-cert", default=None, help="TLS: this client's certificate")
    sweep.add_argument("--tls-key", default=None, help="TLS: this client's private key")
    sweep.add_argument("--cache-root", default=None, help="shared reference cache folder (absolute; on a cluster a "
                       "shared filesystem; default <cache folder>/references)")
    sweep.add_argument("--tables-root", default=None, help="shared trained light-table cache folder (absolute; on a "
                       "cluster a shared filesystem; default the config's tables.root, else <cache folder>/tables)")

    report = sub.add_parser("report", help="write a Markdown report from run directories, or an aggregated report "
                            "from a sweep folder")
    report.add_argument("runs", type=Path, nargs="+")
    report.add_argument("--out", type=Path, default=None, help="report folder (required for run folders; for a "
                        "sweep folder default SWEEP_DIR/report)")

    design = sub.add_parser("design", help="learn sampling techniques by autograd from a YAML config")
    design.add_argument("config", type=Path)
    design.add_argument("--out", type=Path, default=None)
    design.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    _folder_options(design)

    listing = sub.add_parser("list", help="list the registered weighting methods, techniques and scenes")
    listing.add_argument("topic", nargs="?", default=None,
                         help="what to list: methods, techniques, scenes, or any concept or package name "
                              "(default: everything)")
    listing.add_argument("--json", action="store_true", help="one JSON document (with the options' JSON schemas)")
    listing.add_argument("--plugin", dest="plugins", action="append", default=[], metavar="MODULE",
                         help="import this plugin module first (repeatable)")
    return parser


def _folder_options(command: argparse.ArgumentParser) -> None:
    choice = command.add_mutually_exclusive_group()
    choice.add_argument("--overwrite", action="store_true",
                        help="replace a run in --out (the old run stays intact until the new one is complete)")
    choice.add_argument("--resume", action="store_true",
                        help="keep a complete run of the same config in --out; redo an incomplete one")


def _on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)   # unwinds like an exception: the staging folder is deleted


class _StderrHandler(logging.StreamHandler):
    """Writes to the current ``sys.stderr`` (looked up at each message, not at creation)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def _log_to_stderr() -> None:
    """One-line messages of the package (kept runs, healed cache entries) as ``mislab: ...``."""
    logger = logging.getLogger("mislab")
    if not any(isinstance(handler, _StderrHandler) for handler in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("mislab: %(message)s"))
        logger.addHandler(handler)
    logger.setLevel(logging.INFO)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _log_to_stderr()
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:   # not the main thread
        previous = None
    try:
        return _main(args)
    except KeyboardInterrupt:
        print("mislab: interrupted; --out was left as it was", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(args: argparse.Namespace) -> int:
    from mislab.config import ConfigError, load_config
    from mislab.plugins import PluginError
    from mislab.runs import RunFolderError

    try:
        if args.command == "run":
            from mislab.kinds import config_kind, run_kind_config
            from mislab.runs import provenance

            raw = load_config(args.config, args.overrides)
            raw.pop("sweep", None)      # a config's sweep block is for `mislab sweep`
            out = args.out or Path("runs") / args.config.stem
            if config_kind(raw) == "design":
                raise ConfigError("config: key 'design': a technique-design config; run it with `mislab design`")
            with provenance(args.overrides):
                result = run_kind_config(raw, out, overwrite=args.overwrite, resume=args.resume)
            print(f"run written to {out}" if result is None else str(result))
        elif args.command == "sweep":
            return _sweep(args)
        elif args.command == "report":
            from mislab.report import write_report

            path = write_report(args.runs, args.out)
            print(f"report written to {path}")
        elif args.command == "design":
            from mislab.runs import provenance

            raw = load_config(args.config, args.overrides)
            raw.pop("sweep", None)
            out = args.out or Path("runs") / ("design-" + args.config.stem)
            from mislab.design.run import run_config as run_design

            with provenance(args.overrides):
                run_design(raw, out, overwrite=args.overwrite, resume=args.resume)
            print(f"design run written to {out}")
        elif args.command == "list":
            from mislab.listing import listing
            from mislab.plugins import import_plugin

            for name in args.plugins:
                import_plugin(name, where="", source="--plugin")
            try:
                text = listing(args.topic, as_json=args.json)
            except ValueError as error:
                if isinstance(error, ConfigError):
                    raise
                print(f"mislab list: {error}", file=sys.stderr)
                return 2
            sys.stdout.write(text)
    except PluginError as error:
        print(f"mislab: {error}", file=sys.stderr)
        return 2
    except ConfigError as error:
        print(f"mislab: invalid config: {error}", file=sys.stderr)
        return 2
    except RunFolderError as error:
        print(f"mislab: {error}", file=sys.stderr)
        return 2
    return 0


def _sweep(args: argparse.Namespace) -> int:
    """``mislab sweep``: one line per run done or failed now, a summary (which counts the runs kept
    from an earlier sweep: no line each); exit 1 when a run failed."""
    from mislab.sweep import run_sweep
    from mislab.sweep.engines import dask_security

    if args.workers is not None and args.workers < 1:
        print("mislab: sweep --workers: must be >= 1", file=sys.stderr)
        return 2
    try:
        security = dask_security(args.tls_ca_file, args.tls_cert, args.tls_key)
    except ValueError as error:
        print(f"mislab: sweep: {error}", file=sys.stderr)
        return 2

    def report(result: dict) -> None:
        if result["status"] == "kept":
            return
        line = f"  {result['status']:<6} {result['name']}"
        if result.get("seconds") is not None:
            line += f"  ({result['seconds']:.1f} s)"
        if result.get("error"):
            line += f": {result['error']}"
        print(line, flush=True)

    try:
        outcome = run_sweep(args.config, args.out, args.overrides, args.grid, args.zipped, engine=args.engine,
                            workers=args.workers, address=args.address, security=security,
                            cache_root=args.cache_root, tables_root=args.tables_root, report=report)
    except KeyboardInterrupt:
        print("mislab: sweep interrupted; finished runs are kept, unfinished ones left nothing behind: rerun the "
              "same command to resume", file=sys.stderr)
        return 130
    print(outcome.summary())
    return 1 if outcome.count("failed") else 0
