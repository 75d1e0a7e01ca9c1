"""``python -m flexarm_bringup ...`` is the ``flexarm`` command."""

import sys

from flexarm_tools.cli import main

sys.exit(main())
