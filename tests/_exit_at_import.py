"""A plug-in module that ends the process at import (for the --register tests)."""

import sys

sys.exit(3)
