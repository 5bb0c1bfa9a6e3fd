"""``python -m plume_rl``: the ``plume-rl`` command."""

import sys

from plume_rl.cli import main

sys.exit(main())
