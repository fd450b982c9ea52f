"""The `kin` command line: a dispatcher over subcommand modules.

Adding a verb: write a module with `add_parsers(subparsers)` that registers its verb(s) with
`command(subparsers, name, run, help=...)` (run: `(args) -> int`), then list the module in
COMMAND_MODULES. The dispatcher owns the rest: the global options, the ROS environment of the
command, and the error policy:
  exit 0  done
  exit 1  the command ran but could not do its job (raise Failed; e.g. a topic never appeared)
  exit 2  the user's error: bad arguments, KinError/ConfigError, unknown types, missing files
  exit 130  Ctrl-C
Errors are one line `kin: error: ...` on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from kin_common.errors import DdsWedged, KinError

# Modules providing verbs, in --help order. Each exposes add_parsers(subparsers).
COMMAND_MODULES: list[str] = [
    "kin_bringup.introspect",  # topics, nodes, echo, hz, sim, command
    "kin_bringup.record",  # record
    "kin_bringup.commands",  # run, plot, learn, bench
    "kin_bringup.reproduce",  # reproduce
]

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")


class Failed(Exception):
    """The command was valid but could not do its job (exit 1)."""

    exit_code = EXIT_FAILED


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + error
        self.exit(EXIT_USAGE, f"kin: error: {message} (see '{self.prog} --help')\n")


def _global_options(suppress: bool) -> argparse.ArgumentParser:
    # The same options before or after the verb (`kin --domain 3 topics`, `kin topics --domain 3`):
    # on the verb's parser they default to SUPPRESS so they do not overwrite the top level's.
    p = argparse.ArgumentParser(add_help=False)
    default = argparse.SUPPRESS if suppress else None
    p.add_argument("--domain", type=int, metavar="N", default=default,
                   help="ROS_DOMAIN_ID for this command (0..232)")
    p.add_argument("--discovery", type=str.upper, choices=DISCOVERY_RANGES, metavar="RANGE", default=default,
                   help="ROS_AUTOMATIC_DISCOVERY_RANGE for this command "
                        "(graph verbs default to LOCALHOST when it is unset or OFF)")
    return p


def command(subparsers, name: str, run: Callable[[argparse.Namespace], int], help: str,
            graph: bool = False, **kwargs) -> argparse.ArgumentParser:
    """Register one verb. `graph=True`: it talks to nodes in other processes, so discovery is
    widened to LOCALHOST unless the user chose a range (OFF would make every graph look empty)."""
    p = subparsers.add_parser(name, help=help, description=kwargs.pop("description", help),
                              parents=[_global_options(suppress=True)], **kwargs)
    p.set_defaults(run=run, graph=graph)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="kin", description="Kin: inter-robot kinematic knowledge transfer on ROS 2.",
                     parents=[_global_options(suppress=False)])
    sub = parser.add_subparsers(dest="verb", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError as e:
            # One broken verb module (e.g. a missing optional dependency) must not take every
            # other verb down with it.
            print(f"kin: warning: commands of {name} unavailable: {e}", file=sys.stderr)
            continue
        module.add_parsers(sub)
    return parser


@contextmanager
def ros_environment(args: argparse.Namespace) -> Iterator[None]:
    """ROS_DOMAIN_ID / discovery range for this command, restored afterwards (so main() can be
    called in-process by tests). rmw reads both when a Context is initialised."""
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    try:
        if args.domain is not None:
            if not 0 <= args.domain <= 232:
                raise KinError(f"--domain: got {args.domain}; allowed: 0..232")
            os.environ["ROS_DOMAIN_ID"] = str(args.domain)
        if args.discovery is not None:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = args.discovery
        elif getattr(args, "graph", False) and os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF").upper() in ("", "OFF"):
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _error(message: str, code: int) -> int:
    first = str(message).strip().splitlines()
    print(f"kin: error: {first[0] if first else 'failed'}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    except SystemExit as e:  # --help (0) or a usage error, already printed on one line
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    if getattr(args, "run", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        with ros_environment(args):
            return int(args.run(args) or 0)
    except KinError as e:
        return _error(str(e), EXIT_USAGE)
    except Failed as e:
        return _error(str(e), e.exit_code)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        return _error(f"{e.filename}: {e.strerror}" if e.filename else str(e), EXIT_USAGE)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except DdsWedged as e:
        # A thread is stuck inside Fast DDS: a normal exit would wait on it in the library's
        # exit handlers. The results are written; leave at once (the node processes follow
        # their lifeline, the folder and domain locks go with the process).
        _error(str(e), e.exit_code)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(e.exit_code)
    except BrokenPipeError:
        # `kin echo ... | head`: the reader left; silence the flush at interpreter exit too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    # `python -m kin_bringup.cli`: run the imported module's main, not this __main__ copy, so
    # the Failed that the verb modules raise is the class main() catches.
    from kin_bringup.cli import main as _main

    raise SystemExit(_main())
