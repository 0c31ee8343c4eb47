"""``python -m tools.cli``: the ``seeker`` command."""

import sys

from tools.cli import main

sys.exit(main())
