"""``python -m atp_warp.tasks.motions``: the ``atp-motions`` command."""

import sys

from atp_warp.tasks.motions.cli import main

sys.exit(main())
