"""Benchmark: a 40-s case-1 run through the FMUs, this checkout against an earlier commit,
side by side in one run.

Run: ``python bench/speed_vs_commit.py [--base acf4aea] [--design DIR] [--repeats 3]
[--controllers aismc hinf] [--target 0.2]``.

For each side (the base commit, in a git worktree, and this checkout) the FMUs are built by
that side's own ``build_fmus.py`` from the same design artefact, and each run is a fresh child
process with that side's package on ``PYTHONPATH``: export the case-1 SSP, then time
``morphsim.cosim.run`` on it (load, simulate with the recorder on, free). The sides alternate,
``--repeats`` times per controller, and the medians are compared. Exits 1 if a ratio misses
``--target`` (this checkout's time over the base's; the issue's target is 1/5).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# One timed run in a child process: the package on PYTHONPATH is the side's own.
CHILD = r"""
import json, os, sys, tempfile, time
from pathlib import Path
root, fmus, law = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
try:
    from morphsim.cosim import run
except ImportError:  # older layouts
    from morphsim.cosim.master import run
from morphsim.scenario import export_ssp, load_scenario
with tempfile.TemporaryDirectory() as tmp:
    runs = export_ssp(load_scenario(root / "scenarios" / "case1.toml"), fmus, tmp)
    ssp = {r.controller: p for r, p in runs}[law]
    t0 = time.perf_counter()
    result = run(ssp, step=0.002)
    wall = time.perf_counter() - t0
    V = result.column("aircraft.V_mps")
    print(json.dumps({"wall_s": wall, "status": result.status, "V_end": float(V[-1]),
                      "V_max_dev": float(abs(V - V[0]).max())}))
sys.stdout.flush()
os._exit(0)  # an FMU with pythonfmu's stock binary may crash in its exit-time teardown
"""


def _worktree(commit: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), commit],
                   check=True, capture_output=True)  # fmt: skip
    return where


def _build(side: Path, out: Path, design: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(side / "src")}
    subprocess.run([sys.executable, str(side / "build_fmus.py"), "--out", str(out), "--design",
                    str(design)], check=True, capture_output=True, env=env, cwd=side)  # fmt: skip


def _timed(side: Path, fmus: Path, law: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(side / "src")}
    done = subprocess.run([sys.executable, "-c", CHILD, str(side), str(fmus), law], env=env,
                          capture_output=True, text=True, check=True, cwd=side)  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="acf4aea", help="the commit to compare against")
    parser.add_argument("--base-dir", type=Path, help="an existing checkout of --base")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--controllers", nargs="+", default=["aismc", "hinf"])
    parser.add_argument("--target", type=float, default=0.2, help="largest time ratio")
    args = parser.parse_args(argv)
    if not (args.design / "controller_design.npz").is_file():
        print(f"no design in {args.design}: run `morphsim design --out {args.design}`",
              file=sys.stderr)  # fmt: skip
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = args.base_dir or _worktree(args.base, tmp / "base")
        sides = {f"base {args.base}": base, "this checkout": ROOT}
        fmus = {}
        for name, side in sides.items():
            fmus[name] = tmp / f"fmus-{len(fmus)}"
            _build(side, fmus[name], args.design.resolve())
        times: dict[tuple[str, str], list[float]] = {}
        ends = {}
        for _ in range(args.repeats):
            for law in args.controllers:
                for name, side in sides.items():
                    out = _timed(side, fmus[name], law)
                    times.setdefault((law, name), []).append(out["wall_s"])
                    ends[(law, name)] = out
        print(f"case 1, 40 s at 2 ms through the FMUs (our master, recorder on), median of "
              f"{args.repeats}, sides alternating:")  # fmt: skip
        print(f"{'controller':<12}{'side':<18}{'wall s':>9}{'runs':>30}")
        ok = True
        for law in args.controllers:
            medians = {}
            for name in sides:
                runs = times[(law, name)]
                medians[name] = statistics.median(runs)
                shown = " ".join(f"{t:.2f}" for t in runs)
                print(f"{law:<12}{name:<18}{medians[name]:>9.2f}{shown:>30}")
            base_s, ours = medians[f"base {args.base}"], medians["this checkout"]
            ratio = ours / base_s
            hit = ratio <= args.target
            ok &= hit
            dev = [ends[(law, n)]["V_max_dev"] for n in sides]
            print(f"{law:<12}{'ratio':<18}{ratio:>9.3f}  ({base_s / ours:.2f}x faster; target "
                  f"<= {args.target:g}: {'ok' if hit else 'MISS'}; max |V - V0| "
                  f"{dev[0]:.6f} vs {dev[1]:.6f} m/s)")  # fmt: skip
        if args.base_dir is None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           capture_output=True)  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
