"""``python -m morphsim``: the command line."""

import sys

from morphsim.cli import main

sys.exit(main())
