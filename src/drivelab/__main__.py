"""``python -m drivelab ...`` is the ``drivelab`` command."""

import sys

from drivelab.cli import main

sys.exit(main())
