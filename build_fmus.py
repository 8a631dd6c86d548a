"""Build the project's FMUs (aircraft, morphing schedule and the four controllers) with pythonfmu.

The FMU adapters are not written yet: ``fmus/aircraft`` and ``fmus/controller`` describe what each
unit will hold. Until then this script says so and exits with status 1, so that no caller mistakes
an empty build for a successful one.
"""

from __future__ import annotations

import sys


def main() -> int:
    print(
        "build_fmus.py: no FMU adapters exist yet (see fmus/aircraft/README.md and "
        "fmus/controller/README.md); nothing was built",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
