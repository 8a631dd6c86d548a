"""``python -m morphsim.cli``: the command line, as ``morphsim`` and ``python -m morphsim``."""

import sys

from morphsim.cli import main

if __name__ == "__main__":  # also imported by tools that walk the package (tests/test_errors.py)
    sys.exit(main())
