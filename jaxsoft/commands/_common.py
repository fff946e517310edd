"""Arguments `jaxsoft` commands share: `--quiet`, `--help-config`, `--out`/`--force`, `--sidecar`;
and the interrupt message of commands that write only at the end."""

from __future__ import annotations

import argparse


def common_arguments(parser, schema):
    """Add `--quiet` and `--help-config` (prints `schema`'s documentation and exits) to `parser`."""
    quiet_argument(parser)
    parser.add_argument(
        "--help-config",
        action=_HelpConfig,
        schema=schema,
        help="print every config key (type, unit, default)",
    )


def quiet_argument(parser):
    parser.add_argument("--quiet", action="store_true", help="no progress lines (errors and results only)")


def output_arguments(parser, default):
    """Add `--out` (default folder `default`, in words) and `--force`."""
    parser.add_argument("--out", help=f"output folder (default: {default})")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs in --out")


def nothing_written(args):
    """What an interrupt leaves of a command that writes its outputs only at the end."""
    return "nothing written (outputs are written only at the end): rerun the same command"


class _HelpConfig(argparse.Action):
    def __init__(self, option_strings, dest, schema, help=None):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)
        self.schema = schema

    def __call__(self, parser, namespace, values, option_string=None):
        print(self.schema.describe())
        parser.exit(0)


def sidecar_argument(parser):
    """Add `--sidecar PATH` (repeatable) for the LOG arguments; `sidecars_for` pairs them."""
    parser.add_argument(
        "--sidecar",
        action="append",
        metavar="PATH",
        help="metadata file (.json or .toml) of the LOG arguments, for logs whose sidecar is not "
        "<log>.json or <log>.toml: once for all LOGs, or once per LOG in order",
    )


def sidecars_for(logs, sidecars):
    """The sidecar of each of `logs` from `--sidecar` values (None: the lookup rule)."""
    if not sidecars:
        return [None] * len(logs)
    if not logs:
        raise ValueError("--sidecar is for LOG arguments, and none is given (in a job file: "
                         'logs = [{ path = "...", sidecar = "..." }])')  # fmt: skip
    if len(sidecars) == 1:
        return sidecars * len(logs)
    if len(sidecars) != len(logs):
        raise ValueError(f"--sidecar given {len(sidecars)} times for {len(logs)} LOGs: give it once (for all) "
                         "or once per LOG")  # fmt: skip
    return list(sidecars)
