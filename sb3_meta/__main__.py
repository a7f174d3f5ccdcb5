"""``python -m sb3_meta``: the ``sb3-meta`` command."""

import sys

from sb3_meta.cli import main

sys.exit(main())
