"""``python -m slungsim``: the same as the ``slungsim`` command."""

import sys

from slungsim.cli import main

sys.exit(main())
