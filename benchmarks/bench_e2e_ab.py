"""A change on the browser's side, side by side: what extra Chromium flags or another viewer
do to the e2e's CPU, wall time and figures.

Run: ``.venv/bin/python benchmarks/bench_e2e_ab.py --store STORE --scene NAME
[--flags=--disable-gpu-compositing | --client-dir OLD/client] [--rounds 4] [--reps 2]
[--networks paper]``

Runs the end-to-end benchmark (``run_e2e``, as ``nerfhub bench e2e --store STORE --scene
NAME --networks NETWORKS --reps REPS``) once as it is (``CHROMIUM_ARGS``, the checkout's
viewer) and once changed — ``--flags`` added to Chromium's arguments, and/or the server
serving ``--client-dir``'s viewer (a ``client/`` folder with its ``node_modules``, e.g. a
``git worktree`` of another commit) — alternating, for ``--rounds`` rounds (each run its
own output folder in a temporary directory). Per run it prints the wall time, the whole
machine's busy CPU seconds (``/proc/stat``: Chromium's processes, the harness and the
server; run it with nothing else on the machine), the scene's headline latency reduction
at the first network, and this browser's smoothness benchmark (fps per width); then the
medians of each side and their ratios. The e2e is CPU-bound on a small machine, so its CPU
is what bounds its time. Results of earlier comparisons: docs/results/e2e.md.
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfhub.offline.evaluate.e2e.config import CHROMIUM_ARGS, E2EConfig  # noqa: E402
from nerfhub.offline.evaluate.e2e.run import run_e2e  # noqa: E402
from nerfhub.offline.runtime.jax_cache import configure  # noqa: E402


def busy_seconds() -> float:
    """CPU seconds the whole machine has spent busy since boot (``/proc/stat``, all CPUs)."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:9]]
    idle = fields[3] + fields[4]  # idle + iowait
    return (sum(fields) - idle) / 100.0  # USER_HZ


def one_run(
    args: argparse.Namespace, extra: list[str], client: Path | None, out: Path
) -> dict[str, Any]:
    changed = [*extra, *(["--client-dir", str(client)] if client else [])]
    config = E2EConfig.from_options(
        out=out,
        stores=[args.store],
        scenes=[args.scene],
        reps=args.reps,
        networks=args.networks,
        serve_args=["--client-dir", str(client)] if client else [],
        chromium_args=[*CHROMIUM_ARGS, *extra],
        command=shlex.join(["benchmarks/bench_e2e_ab.py", *changed]),
    )
    configure()  # the training figures compile with JAX, as under ``nerfhub bench e2e``
    b0, t0 = busy_seconds(), time.monotonic()
    report = run_e2e(config)
    wall, cpu = time.monotonic() - t0, busy_seconds() - b0
    heads = report.headline[args.scene]
    first = next(iter(heads))
    reduction = heads[first].latency_reduction
    if reduction is None:
        raise SystemExit(f"no latency reduction at {first} with {changed}")
    bench = report.scenes[0].benchmark_here or {}
    fps = (bench.get("report") or {}).get("fps") or {}
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "network": first,
        "reduction": float(reduction),
        "fps": {int(w): float(f) for w, f in fps.items()},
    }


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--store", required=True, type=Path, help="a store with the scene")
    ap.add_argument("--scene", required=True)
    ap.add_argument(
        "--flags",
        default=None,
        help="the Chromium flags to add, one string (write --flags=--a, since it starts with "
        "--; default --disable-gpu-compositing unless --client-dir)",
    )
    ap.add_argument(
        "--client-dir",
        type=Path,
        default=None,
        help="the changed side serves this viewer (a client/ folder with its node_modules)",
    )
    ap.add_argument("--rounds", type=int, default=4, help="runs of each side (default 4)")
    ap.add_argument("--reps", type=int, default=2, help="the e2e's --reps (default 2)")
    ap.add_argument("--networks", default="paper", help="the e2e's --networks (default paper)")
    args = ap.parse_args()
    if not (args.store / "catalogs" / f"{args.scene}.json").is_file():
        ap.error(
            f"--store {args.store}: no catalogs/{args.scene}.json (build it with `nerfhub build`)"
        )
    if args.rounds < 1 or args.reps < 1:
        ap.error("--rounds and --reps: at least 1")
    if args.client_dir is not None and not (args.client_dir / "index.html").is_file():
        ap.error(f"--client-dir {args.client_dir}: no index.html (give a client/ folder)")
    if args.client_dir is not None and not (args.client_dir / "node_modules" / "three").is_dir():
        ap.error(
            f"--client-dir {args.client_dir}: no node_modules/three (copy the checkout's "
            "client/node_modules into it, or run `npm ci` there)"
        )
    if args.flags is None:
        args.flags = "" if args.client_dir else "--disable-gpu-compositing"
    extra = shlex.split(args.flags)
    if not extra and args.client_dir is None:
        ap.error("--flags: give at least one Chromium flag (or --client-dir)")
    changed = " ".join([*extra, *([f"viewer {args.client_dir}"] if args.client_dir else [])])
    sides: dict[str, tuple[list[str], Path | None]] = {
        "as is": ([], None),
        changed: (extra, args.client_dir),
    }
    got: dict[str, list[dict[str, Any]]] = {name: [] for name in sides}
    with tempfile.TemporaryDirectory(prefix="bench-flags-") as tmp:
        for r in range(args.rounds):
            order = list(sides.items()) if r % 2 == 0 else list(sides.items())[::-1]
            for i, (name, (flags, client)) in enumerate(order):
                res = one_run(args, flags, client, Path(tmp) / f"{r}-{i}")
                got[name].append(res)
                fps = ", ".join(f"w{w} {f:.2f}" for w, f in sorted(res["fps"].items()))
                print(
                    f"round {r} {name:28s} wall {res['wall_s']:6.1f} s  CPU {res['cpu_s']:6.1f} s"
                    f"  headline ({res['network']}) {res['reduction']:6.1%}  fps {fps}",
                    flush=True,
                )
    print("\nmedians:")
    med = {
        name: {k: statistics.median(x[k] for x in runs) for k in ("wall_s", "cpu_s", "reduction")}
        for name, runs in got.items()
    }
    for name, m in med.items():
        print(
            f"  {name:28s} wall {m['wall_s']:6.1f} s  CPU {m['cpu_s']:6.1f} s"
            f"  headline {m['reduction']:6.1%}"
        )
    a, b = med["as is"], med[changed]
    print(
        f"  ratio (changed / as is): wall {b['wall_s'] / a['wall_s']:.3f}, CPU "
        f"{b['cpu_s'] / a['cpu_s']:.3f}, headline {b['reduction'] - a['reduction']:+.1%} points"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
