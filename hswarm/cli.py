"""The ``hswarm`` command line: one entry point over the core, the envs and the runtime.

Each subcommand lives in its own module exposing ``configure(parser)`` and ``main(args) -> int``;
modules are imported only when their subcommand runs, so ``hswarm agent`` starts fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help).  "bench X" commands sit in their own group.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("hswarm.lab.demo", "solve a random MDP with 2^10 actions as V, Q and H"),
    "run": ("hswarm.lab.run", "train, start the agent processes and the plant, report"),
    "agent": ("agents.process", "one agent process: state in, its bits out, over Zenoh"),
    "plant": ("agents.plant", "the plant process: hosts the swarm env and aggregates bits"),
    "router": ("agents.router", "a Zenoh router for multi-host swarms"),
    "cluster": ("agents.cluster", "a virtual cluster in network namespaces: up|down|status|run"),
    "certs": ("agents.certs", "a CA and mutual-TLS certificates for the router, plant, agents"),
    "swap": ("agents.swap", "hand a running plant a new policy, swapped in live at one step"),
    "train": ("hswarm.lab.train", "learn a policy from sample files (hswarm run --record)"),
    "experiment": ("hswarm.lab.experiment", "reproduce the paper's Figure 2 for a domain"),
    "tune": ("hswarm.lab.tune", "choose ψ by cross-validation on tuning seeds, as a preset"),
}
BENCHES: dict[str, tuple[str, str]] = {
    "select": ("hswarm.lab.bench_select", "H select vs exhaustive Q and V+model argmax"),
    "swarm": ("hswarm.lab.bench_swarm", "per-step latency of the swarm over Zenoh vs centralised"),
    "coordination": ("hswarm.lab.bench_coordination", "h vs sequential vs central coordination"),
    "envs": ("hswarm.lab.bench_envs", "bicycle run-steps per second, 1 vs 100 runs"),
    "startup": ("hswarm.lab.bench_startup", "swarm start-up: failures and join time per Zenoh "
                "setting"),
    "faults": ("hswarm.lab.bench_faults", "fault drills: stay-up fraction vs kills, drops, flips"),
    "chaos": ("hswarm.lab.bench_chaos", "soak: random single faults, one at a time, on a realtime "
              "bicycle with replicas and two planes"),
    "lp": ("hswarm.lab.lp_options", "LP solver paths (warm starts, presolve, constraint "
           "generation) on one training run"),
}


def _load(module: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            return None
        raise


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the module of the subcommand named in ``argv`` is imported."""
    argv = list(sys.argv[1:] if argv is None else argv)
    words = [w for w in argv if not w.startswith("-")]
    parser = argparse.ArgumentParser(
        prog="hswarm",
        description="Decentralised control with large action sets (H-value functions).",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(group, name: str, module: str, help_: str, wanted: bool) -> None:
        if not wanted:
            group.add_parser(name, help=help_)
            return
        mod = _load(module)
        if mod is None:
            group.add_parser(name, help=help_ + " (not available in this build)")
            return
        p = group.add_parser(name, help=help_, description=(mod.__doc__ or help_).strip())
        mod.configure(p)
        p.set_defaults(_main=mod.main)

    first = words[0] if words else None
    for name, (module, help_) in COMMANDS.items():
        add(sub, name, module, help_, first == name)
    bench = sub.add_parser("bench", help="benchmarks measured side by side in one run")
    bsub = bench.add_subparsers(dest="bench", metavar="BENCH")
    second = words[1] if first == "bench" and len(words) > 1 else None
    for name, (module, help_) in BENCHES.items():
        add(bsub, name, module, help_, second == name)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.version:
        from hswarm import __version__

        print(f"hswarm {__version__}")
        return 0
    if not hasattr(args, "_main"):
        parser.print_help()
        return 2
    try:
        rc = int(args._main(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        rc = 130
    session = sys.modules.get("agents.session")  # loaded by the runtime commands only
    return session.finish(rc) if session is not None else rc


def entry() -> None:
    """The process's entry point (the ``hswarm`` script, ``python -m hswarm.cli``): :func:`main`,
    then the exit -- without the interpreter's teardown once the runtime opened Zenoh sessions
    (:func:`agents.session.exit_process`).  Tests call :func:`main` in-process instead."""
    rc = main()
    session = sys.modules.get("agents.session")
    if session is not None:
        session.exit_process(rc)
    sys.exit(rc)


if __name__ == "__main__":
    entry()
