"""The `jaxsoft` command: parse arguments, call the library, report. No logic of its own."""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from importlib import metadata
from pathlib import Path

from jaxsoft.commands._progress import Progress
from jaxsoft.interrupts import PENDING, holding

# Subcommand name -> module in jaxsoft.commands defining `register(subparsers)`.
COMMANDS = ("simulate", "identify", "predict", "montecarlo", "kinematics")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxsoft",
        description="Simulate, identify and Monte-Carlo planar extensible continuum robot arms.",
    )
    parser.add_argument("--version", action="version", version=f"jaxsoft {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"jaxsoft.commands.{name}")
        except ModuleNotFoundError as error:
            if error.name != f"jaxsoft.commands.{name}":
                raise
            continue
        module.register(sub)
    return parser


def version() -> str:
    """The installed jaxsoft version (from the package metadata)."""
    try:
        return metadata.version("jaxsoft")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM, as KeyboardInterrupt is on SIGINT."""


def _raise_for(signum, frame):
    """The handler of SIGINT and SIGTERM: raise `KeyboardInterrupt` / `Terminated` (later,
    inside `jaxsoft.interrupts.held()`), and keep it in `PENDING`, so that the next progress
    line raises it again if it was swallowed."""
    stop = KeyboardInterrupt if signum == signal.SIGINT else Terminated
    PENDING.append(stop)
    if not holding():
        raise stop


def _quiet_swallowed_stop(previous_hook):
    """A `sys.unraisablehook` that stays silent about our own signal exceptions when Python
    swallowed them (raised inside a garbage-collector callback, say): they are in `PENDING`
    and raised again at the next progress line. Anything else goes to `previous_hook`."""

    def hook(unraisable):
        if isinstance(unraisable.exc_value, (KeyboardInterrupt, Terminated)) and PENDING:
            return
        previous_hook(unraisable)

    return hook


# Exit codes of a run stopped by a signal: 128 + the signal number, as shells report.
INTERRUPT_CODES = {KeyboardInterrupt: 128 + signal.SIGINT, Terminated: 128 + signal.SIGTERM}


def use_compilation_cache():
    """Keep XLA's compiled programs on disk between runs (JAX's persistent compilation
    cache), in `$JAXSOFT_CACHE_DIR` or `~/.cache/jaxsoft/xla`; `JAXSOFT_CACHE_DIR=off`
    disables it. A repeated `jaxsoft identify` or `montecarlo` then skips most of its
    compilation (tens of seconds on a 2-core CPU)."""
    folder = os.environ.get("JAXSOFT_CACHE_DIR", str(Path.home() / ".cache" / "jaxsoft" / "xla"))
    if folder.lower() in ("off", "0", "none", ""):
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    use_compilation_cache()
    args.progress = Progress(quiet=getattr(args, "quiet", False))
    in_main_thread = threading.current_thread() is threading.main_thread()
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = [signal.signal(sig, _raise_for) for sig in signals] if in_main_thread else None
    previous_hook, sys.unraisablehook = sys.unraisablehook, _quiet_swallowed_stop(sys.unraisablehook)
    try:
        return int(args.run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as error:
        print(f"jaxsoft {args.command}: error: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as stop:
        name = "SIGINT" if isinstance(stop, KeyboardInterrupt) else "SIGTERM"
        print(
            f"\njaxsoft {args.command}: stopped by {name}; {args.interrupted(args)}",
            file=sys.stderr,
            flush=True,
        )
        return INTERRUPT_CODES[type(stop)]
    finally:
        sys.unraisablehook = previous_hook
        if in_main_thread:
            for sig, handler in zip(signals, previous):
                signal.signal(sig, handler)
            PENDING.clear()


def command(argv=None) -> int:
    """The `jaxsoft` command: `main`, except that a run stopped by a signal leaves at once
    (`os._exit`), once its message is out. Python's teardown is skipped there because
    XLA's runtime threads can still be releasing a stopped call's buffers then, and one
    that needs Python during the teardown aborts the process (exit -6 instead of 130/143).
    The checkpoints a stopped run keeps are closed files by then."""
    code = main(argv)
    if code in INTERRUPT_CODES.values():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(command())
