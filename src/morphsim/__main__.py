"""``python -m morphsim``: the command line."""

import sys

from morphsim.cli import main

if __name__ == "__main__":
    sys.exit(main())
