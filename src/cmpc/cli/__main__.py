"""``python -m cmpc.cli``: the command line."""

import sys

from cmpc.cli import main

sys.exit(main())
