"""``python -m ehss_fmi.sweep SPEC ...``: the sweep subcommand on its own."""

import sys

from .cli import main

sys.exit(main(["sweep", *sys.argv[1:]]))
