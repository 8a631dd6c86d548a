"""Benchmark: a 40-s case-1 run through the FMUs, this checkout against an earlier commit,
side by side in one run.

Run: ``python bench/speed_vs_commit.py [--base acf4aea] [--design DIR] [--repeats 3]
[--controllers aismc hinf] [--target 0.2]``.

For each side (the base commit, in a git worktree, and this checkout) the FMUs are built by
that side's own ``build_fmus.py`` from the same design artefact, and each run is a fresh child
process with that side's package on ``PYTHONPATH``: export the case-1 SSP, then time
``morphsim.cosim.run`` on it (load, simulate with the recorder on, free).

This machine's speed swings by up to 2x within minutes, so runs one after the other compare
different machines. By default (``--mode concurrent``) each base run is started together with
runs of ours one after another on the other core (each a fresh process, a first run as the
base's), and the ratio is the median of ours that ran within the base run over that base run:
both sides on the same machine at the same time. ``--mode alternate`` runs them one after the
other. Either way ``--repeats`` times per controller; the ratio is the median of the repeats'
ratios. Exits 1 if a ratio misses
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
root, fmus, law, count = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
try:
    from morphsim.cosim import run
except ImportError:  # older layouts
    from morphsim.cosim.master import run
from morphsim.scenario import export_ssp, load_scenario
with tempfile.TemporaryDirectory() as tmp:
    runs = export_ssp(load_scenario(root / "scenarios" / "case1.toml"), fmus, tmp)
    ssp = {r.controller: p for r, p in runs}[law]
    for _ in range(count):
        start, t0 = time.time(), time.perf_counter()
        result = run(ssp, step=0.002)
        wall = time.perf_counter() - t0
        V = result.column("aircraft.V_mps")
        print(json.dumps({"wall_s": wall, "start": start, "end": time.time(),
                          "status": result.status, "V_end": float(V[-1]),
                          "V_max_dev": float(abs(V - V[0]).max())}), flush=True)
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


def _child(side: Path, fmus: Path, law: str, count: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(side / "src")}
    return subprocess.Popen([sys.executable, "-c", CHILD, str(side), str(fmus), law,
                             str(count)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=side)  # fmt: skip


def _runs(child: subprocess.Popen) -> list[dict]:
    out, err = child.communicate()
    if child.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({child.returncode}): {err[-2000:]}")
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def _timed(side: Path, fmus: Path, law: str) -> dict:
    return _runs(_child(side, fmus, law, 1))[-1]


def _concurrent(base: tuple, ours: tuple, law: str) -> tuple[dict, list[dict]]:
    """One base run, and runs of ours one after another on the other core while it lasts,
    each in a fresh process (a first run, as the base's): both sides see the same machine at
    the same time. Ours that ran wholly within the base run are returned (at least one: else
    the one that overlapped it most)."""
    slow = _child(*base, law, 1)
    mine = []
    while slow.poll() is None:
        mine += _runs(_child(*ours, law, 1))
    theirs = _runs(slow)[-1]
    inside = [r for r in mine if r["start"] >= theirs["start"] and r["end"] <= theirs["end"]]
    if not inside:
        inside = [max(mine, key=lambda r: min(r["end"], theirs["end"])
                      - max(r["start"], theirs["start"]))]  # fmt: skip
    return theirs, inside


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="acf4aea", help="the commit to compare against")
    parser.add_argument("--base-dir", type=Path, help="an existing checkout of --base")
    parser.add_argument("--design", type=Path, default=ROOT / "results" / "design")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--controllers", nargs="+", default=["aismc", "hinf"])
    parser.add_argument("--target", type=float, default=0.2, help="largest time ratio")
    parser.add_argument("--mode", choices=("concurrent", "alternate"), default="concurrent",
                        help="concurrent (default): each base run beside runs of ours on the "
                        "other core, so that both see the same machine; alternate: one after "
                        "the other")  # fmt: skip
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
        ratios: dict[str, list[float]] = {}
        ends = {}
        base_name, ours_name = list(sides)
        for _ in range(args.repeats):
            for law in args.controllers:
                if args.mode == "alternate":
                    pair = {n: [_timed(side, fmus[n], law)] for n, side in sides.items()}
                else:
                    theirs, mine = _concurrent((base, fmus[base_name]), (ROOT, fmus[ours_name]),
                                               law)  # fmt: skip
                    pair = {base_name: [theirs], ours_name: mine}
                for name, outs in pair.items():
                    times.setdefault((law, name), []).extend(o["wall_s"] for o in outs)
                    ends[(law, name)] = outs[-1]
                ours_s = statistics.median(o["wall_s"] for o in pair[ours_name])
                ratios.setdefault(law, []).append(ours_s / pair[base_name][0]["wall_s"])
        how = (
            "sides alternating"
            if args.mode == "alternate"
            else "sides concurrent: each base run beside runs of ours on the other core"
        )
        print(f"case 1, 40 s at 2 ms through the FMUs (our master, recorder on), "
              f"{args.repeats} repeats, {how}:")  # fmt: skip
        print(f"{'controller':<12}{'side':<18}{'wall s':>9}  runs")
        ok = True
        for law in args.controllers:
            medians = {}
            for name in sides:
                runs = times[(law, name)]
                medians[name] = statistics.median(runs)
                shown = " ".join(f"{t:.2f}" for t in runs)
                print(f"{law:<12}{name:<18}{medians[name]:>9.2f}  {shown}")
            base_s, ours = medians[f"base {args.base}"], medians["this checkout"]
            # The median of the repeats' ratios: each compares runs on the same machine state.
            ratio = statistics.median(ratios[law])
            print(f"{law:<12}{'repeat ratios':<18}{'':>9}  "
                  f"{' '.join(f'{r:.3f}' for r in ratios[law])}")  # fmt: skip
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
