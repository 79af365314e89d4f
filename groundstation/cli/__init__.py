"""``tombo-gs``: the one entry point. Each command group registers its own commands (``register``); this module
builds the parser from them, checks the extras a command needs, and turns errors into one line and an exit
status."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from groundstation import __version__
from groundstation.cli import bench, emulate, fly, live, operator
from groundstation.cli.options import CLOSED_PIPE_EXIT
from groundstation.core.errors import GroundStationError

__all__ = ["build_parser", "main", "needed_extras"]


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The whole parser; with ``argv``, only the bench it names gets its flags (the others would import the
    emulators for nothing)."""
    parser = argparse.ArgumentParser(
        prog="tombo-gs",
        description="Ground station for the collision-tolerant Tombo quadrotor.",
    )
    parser.add_argument("--version", action="version", version=f"tombo-gs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    fly.register(sub)
    operator.register(sub)
    live.register(sub)
    emulate.register(sub)
    bench.register(sub, argv)
    return parser


#: The packages of each extra (pyproject.toml's [project.optional-dependencies]), looked for before a
#: command that needs them starts: a bench must not run for minutes and then fail on its plot's import.
EXTRA_PACKAGES = {
    "view": ("rerun",),
    "emulators": ("pymavlink", "numba"),
    "bench": ("pymavlink", "numba", "scipy", "matplotlib", "httpx"),
    "cluster": ("dask", "distributed"),
}


#: The extra that brings each package, for the error that names the extra to install (a package of the
#: emulators is named by that extra, though [bench] brings it too).
EXTRA_OF = {package: extra for extra in ("bench", "cluster", "view", "emulators") for package in EXTRA_PACKAGES[extra]}
EXTRA_OF["llvmlite"] = "emulators"  # numba's compiler


def needed_extras(args: argparse.Namespace) -> list[str]:
    """The extras a parsed command line needs."""
    command = args.command
    if command == "bench":
        return ["bench", *(["cluster"] if getattr(args, "executor", None) == "dask" else [])]
    if command == "sim" or (command == "emulate" and args.device == "drone"):
        return ["emulators"]
    if command == "view":
        return ["view"]
    return []


def require_extras(args: argparse.Namespace) -> None:
    """Raise ModuleNotFoundError for the first package missing from an extra this command needs (``main``
    turns it into the line that names the extra)."""
    import importlib.util

    for extra in needed_extras(args):
        for package in EXTRA_PACKAGES[extra]:
            if importlib.util.find_spec(package) is None:
                raise ModuleNotFoundError(f"No module named {package!r}", name=package)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv else "?"
    try:
        args = build_parser(argv).parse_args(argv)
        command = args.command
        require_extras(args)
        return int(args.func(args))
    except GroundStationError as exc:
        print(f"tombo-gs {command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        if command == "bench" and extra == "emulators":
            extra = "bench"  # the bench extra brings the emulators too
        print(
            f"tombo-gs {command}: error: this needs the [{extra}] extra ({exc.name} is not installed): "
            f"pip install 'tombo-gs[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # stdout's reader quit (`| head`): what it wanted it has; end quietly
        from groundstation.io.sinks import quiet_closed_stdout

        quiet_closed_stdout()
        return CLOSED_PIPE_EXIT
