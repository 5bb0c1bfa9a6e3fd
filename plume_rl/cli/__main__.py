"""``python -m plume_rl.cli``: the ``plume-rl`` command."""

import sys

from plume_rl.cli import main

sys.exit(main())
