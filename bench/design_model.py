"""Benchmark: `morphsim design-model` from a cold and from a warm LPV cache, side by side.

Run: ``python bench/design_model.py``. Each case runs the real command in a fresh process (so
imports count, as for a user), against the 60 s target for the cold case on 2 cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

TARGET_S = 60.0


def run(cache: str, out: str) -> float:
    env = {**os.environ, "MORPHSIM_CACHE_DIR": cache}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "morphsim.cli", "design-model", "--out", out, "--json"],
                   check=True, env=env, stdout=subprocess.DEVNULL)  # fmt: skip
    return time.perf_counter() - start


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        cache, out = os.path.join(tmp, "cache"), os.path.join(tmp, "out")
        cold = run(cache, out)
        warm = run(cache, out)
    print(f"{'case':<22s}{'seconds':>10s}{'vs cold':>10s}{'vs target':>11s}")
    for name, seconds in (("cold cache", cold), ("warm LPV cache", warm)):
        print(f"{name:<22s}{seconds:10.2f}{seconds / cold:10.2f}{seconds / TARGET_S:11.2f}")
    print(f"cold run {'meets' if cold <= TARGET_S else 'MISSES'} the {TARGET_S:.0f} s target")
    return 0 if cold <= TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
