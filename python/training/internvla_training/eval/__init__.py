"""`python -m internvla_training eval`: replay many episodes with one policy bundle, in this process
or on a Ray cluster, and sum them up.

    python -m internvla_training eval --bundle DIR [--embodiment FILE] --episodes PATH [PATH …] --out DIR
        [--seed S] [--every N] [--ray local|ADDRESS] [--workers N] [--cpus-per-worker C] [--json]

Episodes: files, directories (every `.mcap` file and rosbag2 directory directly inside, as
`internvla infer DIR` takes them; our `*.internvla.*` outputs excepted) and globs (`**` recurses).
Each episode runs exactly as `internvla infer EPISODE --bundle DIR [--embodiment FILE] --out
OUT/STEM.internvla.mcap [--every N] --seed S` would (`internvla.replay`): the same seed S for every
episode, so episode k's chunks get the seeds the CLI gives it alone; its outputs in --out are the
CLI's three files (STEM.internvla.mcap, .metrics.json, .png; episodes that share a stem get their
parent folder's name in front). Beside them: summary.json (per-episode metrics keyed by the episode's
absolute path, errors, aggregates weighted by observation count, timings; see `summary`) and
summary.png (per-episode MSE vs the mean predictor's).

--ray local starts a Ray cluster on this machine (no dashboard, no usage statistics) and stops it at
the end; --ray ADDRESS (HOST:PORT of a running head, ray://HOST:PORT, or auto) joins one, after a
TCP check that fails within seconds if nothing answers. Each of --workers N Ray actors (default: the
cluster's CPUs / C) reserves --cpus-per-worker C CPUs (default 1; the runtime uses C threads), loads
the policy once and takes the next episode when it is free. On a cluster, every node must see the
bundle, the episodes and --out at the same paths (a shared filesystem) and have this package and the
`internvla` module installed. Without --ray the same worker runs in this process (the runtime uses
every core).

Faults: an episode whose worker dies (killed, out of memory) runs again on the next free worker (at
most 3 attempts; Ray restarts the actor); an episode that fails (missing, corrupt, a map that does not
fit) is reported in summary.json's `errors` with its message and the others go on. A rerun skips each
episode whose three outputs exist and whose output MCAP's `internvla` metadata record names this
episode, this bundle_hash and this seed (and this --every, when one is given): it is resumable.

Exit status: 0 when every episode ran; 1 when any failed (summary.json and summary.png are still
written); 2 when the eval could not start (bad arguments, the bundle, no Ray, an unreachable cluster).
`--json` prints summary.json on stdout; without it a line per episode and the totals are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading

from .pool import CONNECT_TIMEOUT_S, EvalSetupError
from .run import EXIT_ERROR, EXIT_FAILED, EXIT_OK, EvalConfig, run_eval

__all__ = ["EvalConfig", "EvalSetupError", "main", "run_eval", "EXIT_OK", "EXIT_FAILED", "EXIT_ERROR"]

# ray.init on an address that passed the TCP check but is no Ray head can wait for minutes; the
# command line gives up after this long without a connection.
RAY_INIT_DEADLINE_S = 60.0


def positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: must be at least 1")
    return value


def non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text}: must be 0 or more")
    return value


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m internvla_training eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", required=True, help="policy bundle directory")
    ap.add_argument("--embodiment", help="embodiment TOML with the [mcap] map (default: the bundle's)")
    ap.add_argument("--episodes", required=True, nargs="+", metavar="PATH",
                    help="episode files, directories of episodes, or globs")
    ap.add_argument("--out", required=True, help="output directory (per-episode outputs, summary.json, summary.png)")
    ap.add_argument("--seed", type=non_negative, default=0,
                    help="seed S: chunk k of each episode uses S + k (default 0)")
    ap.add_argument("--every", type=positive, help="run the policy every N observations (default: the bundle's)")
    ap.add_argument("--ray", metavar="local|ADDRESS", help="run on Ray: `local` (a cluster on this machine) or a "
                    "running cluster's address")
    ap.add_argument("--workers", type=positive, help="Ray actors (default: the cluster's CPUs / --cpus-per-worker)")
    ap.add_argument("--cpus-per-worker", type=positive, default=1, help="CPUs (and runtime threads) per Ray actor")
    ap.add_argument("--json", action="store_true", help="print summary.json on stdout")
    return ap


def report(summary: dict) -> None:
    for ep, e in summary["episodes"].items():
        m = e["metrics"]
        note = " (resumed)" if e["resumed"] else "" if e["attempts"] <= 1 else f" ({e['attempts']} attempts)"
        mse = "—" if m.get("mse") is None else f"{m['mse']:.6g}"
        print(f"ok      {ep}: mse {mse}, {m.get('observations')} observations{note}")
    for ep, err in summary["errors"].items():
        print(f"FAILED  {ep}: {err['type']}: {err['message']}")
    agg, t = summary["aggregate"], summary["timing"]
    mse = "—" if agg["mse"] is None else f"{agg['mse']:.6g}"
    rate = "" if t["episodes_per_hour"] is None else f", {t['episodes_per_hour']:.0f} episodes/h"
    print(f"{agg['episodes']} episodes done ({agg['resumed']} resumed), {agg['failed']} failed; weighted mse {mse} "
          f"over {agg['observations']} observations; {t['wall_s']:.1f} s{rate}")


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.ray is None and (args.workers is not None or args.cpus_per_worker != 1):
        parser().error("--workers and --cpus-per-worker need --ray (without it the episodes run in this process)")
    config = EvalConfig(bundle=args.bundle, episodes=args.episodes, out=args.out, embodiment=args.embodiment,
                        seed=args.seed, every=args.every, ray=args.ray, workers=args.workers,
                        cpus_per_worker=args.cpus_per_worker)
    watchdog = None
    if args.ray not in (None, "local"):
        def give_up() -> None:
            print(f"error: --ray {args.ray}: no connection to a Ray cluster within {RAY_INIT_DEADLINE_S:g} s "
                  f"(the port answered a TCP check within {CONNECT_TIMEOUT_S:g} s but no Ray head did)",
                  file=sys.stderr, flush=True)
            os._exit(EXIT_ERROR)

        watchdog = threading.Timer(RAY_INIT_DEADLINE_S, give_up)
        watchdog.daemon = True
        watchdog.start()

    def connected() -> None:
        if watchdog is not None:
            watchdog.cancel()

    try:
        summary, status = run_eval(config, on_connect=connected)
    except EvalSetupError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_ERROR
    except Exception as e:  # the bundle or the embodiment (internvla.Error), the output folder
        import internvla

        if isinstance(e, (internvla.Error, OSError)):
            print(f"error: {type(e).__name__}: {e}", file=sys.stderr)
            return EXIT_ERROR
        raise
    finally:
        connected()
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        print()
    else:
        report(summary)
        print(f"  wrote {os.path.join(args.out, 'summary.json')}, {os.path.join(args.out, 'summary.png')}")
    return status
