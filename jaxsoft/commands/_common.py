"""Arguments every `jaxsoft` command shares: `--quiet` and `--help-config`."""

from __future__ import annotations

import argparse


def common_arguments(parser, schema):
    """Add `--quiet` and `--help-config` (prints `schema`'s documentation and exits) to `parser`."""
    parser.add_argument("--quiet", action="store_true", help="no progress lines (errors and results only)")
    parser.add_argument(
        "--help-config",
        action=_HelpConfig,
        schema=schema,
        help="print every config key (type, unit, default)",
    )


class _HelpConfig(argparse.Action):
    def __init__(self, option_strings, dest, schema, help=None):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)
        self.schema = schema

    def __call__(self, parser, namespace, values, option_string=None):
        print(self.schema.describe())
        parser.exit(0)
