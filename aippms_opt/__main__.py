"""``python -m aippms_opt`` is the ``aippms`` command."""

import sys

from aippms_opt.cli import main

sys.exit(main())
