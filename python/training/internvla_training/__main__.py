"""`python -m internvla_training SUBCOMMAND …`: the command line of the training-side package.

    python -m internvla_training fixtures tokenize|qwen35|vision|policy [ARGS …]
    python -m internvla_training fixtures all
    python -m internvla_training validate --bundle DIR --image NAME=PATH … --state v,… --task TEXT [ARGS …]
    python -m internvla_training eval --bundle DIR --episodes PATH … --out DIR [--ray local|ADDRESS] [ARGS …]
    python -m internvla_training sim-episodes --out DIR --episodes N --seed S [--split train|heldout]
    python -m internvla_training closed-loop --bundle DIR --trials 50 --seed 0 --json [--strip OUT.png]
    python -m internvla_training train --out BUNDLE (--episodes EP.mcap … --embodiment FILE | --synthetic N) [ARGS …]
    python -m internvla_training demo --out DIR [--seed S]

`fixtures NAME` runs one generator of tests/fixtures/ with its own options (`fixtures NAME --help`);
`fixtures all` runs the four in dependency order with their defaults. `validate` runs the Rust module
(`internvla`, installed in this Python) and the PyTorch reference on one observation and prints the max
|Δ| per tap (`validate --help`); its exit status is non-zero when a tap exceeds the budget. `eval`
replays many episodes (`internvla.replay`), in this process or on Ray actors, into per-episode outputs
and a summary.json (`eval --help`); its exit status is non-zero when an episode failed. `sim-episodes`
writes expert episodes of the planar-arm reaching task (internvla_training.sim) as ROS 2 MCAP with their
embodiment.toml; `closed-loop` drives that simulator with a bundle's Rust policy and reports success. `train` runs stage 0 (the
video generator), stage 1 (CE) and stage 2 (CE + video + flow matching) and exports a bundle in the
official layout (`train --help`); `demo` makes the demo bundle from scratch (`demo --help`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# In dependency order: the policy fixtures take their tokenizer from tokenize/qwen_tiny.
FIXTURES = ("tokenize", "qwen35", "vision", "policy")


def run_fixtures(name: str, args: list[str]) -> None:
    names = FIXTURES if name == "all" else (name,)
    if name == "all" and args:
        raise SystemExit(f"`fixtures all` takes no options (got {args}); run one generator to pass options")
    for generator in names:
        print(f"== fixtures {generator}", flush=True)
        importlib.import_module(f"internvla_training.fixtures.{generator}").main(args)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m internvla_training", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    fixtures = commands.add_parser("fixtures", help="regenerate golden fixtures under tests/fixtures/",
                                   description="Regenerates golden fixtures; options after NAME go to that generator.")
    fixtures.add_argument("name", choices=(*FIXTURES, "all"))
    fixtures.add_argument("args", nargs=argparse.REMAINDER, help="options of the generator")
    commands.add_parser("validate", add_help=False, help="Rust module vs PyTorch reference, tap by tap",
                        description="Options after `validate` go to it (`validate --help`).")
    commands.add_parser("eval", add_help=False, help="replay many episodes (optionally on Ray), with a summary",
                        description="Options after `eval` go to it (`eval --help`).")
    commands.add_parser("sim-episodes", add_help=False, help="expert episodes of the planar-arm task (MCAP)",
                        description="Options after `sim-episodes` go to it (`sim-episodes --help`).")
    commands.add_parser("closed-loop", add_help=False, help="a bundle's Rust policy driving the planar-arm simulator",
                        description="Options after `closed-loop` go to it (`closed-loop --help`).")
    commands.add_parser("train", add_help=False, help="train a policy and export its bundle",
                        description="Options after `train` go to it (`train --help`).")
    commands.add_parser("demo", add_help=False, help="episodes → FAST → stats → stages 0-2 → the demo bundle",
                        description="Options after `demo` go to it (`demo --help`).")
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:
        from .train.cli import main as train_main

        raise SystemExit(train_main(argv[1:]))
    if argv[:1] == ["demo"]:
        from .train.demo import main as demo_main

        raise SystemExit(demo_main(argv[1:]))
    if argv[:1] == ["sim-episodes"]:
        from .sim.episodes import main as sim_episodes_main

        raise SystemExit(sim_episodes_main(argv[1:]))
    if argv[:1] == ["closed-loop"]:
        from .closed_loop import main as closed_loop_main

        raise SystemExit(closed_loop_main(argv[1:]))
    if argv[:1] == ["validate"]:
        from . import validate

        raise SystemExit(validate.main(argv[1:]))
    if argv[:1] == ["eval"]:
        from .eval import main as eval_main

        raise SystemExit(eval_main(argv[1:]))
    ns = parser.parse_args(argv)
    if ns.command == "fixtures":
        run_fixtures(ns.name, ns.args)


if __name__ == "__main__":
    main()
