"""``hswarm run <domain>``: train (or load) a policy, start one process per agent, run the plant.

The runtime half is :mod:`agents.launcher` (options, :func:`agents.launcher.run`, the summary);
this module adds what the runtime must not depend on: training a policy with the paper's settings
(:func:`hswarm.lab.paper.train_policy`: the domain's ``run_method`` — H-ALP, or H-ALP refined on
its own samples on the chain — or P&L-2011 for ``--coordination sequential``) when no
``--policy FILE`` is given.
"""

from __future__ import annotations

import argparse
import sys
import time

from agents import launcher
from hswarm.lab.paper import PAPER, domain_key, split_overrides, train_policy


def configure(parser: argparse.ArgumentParser) -> None:
    launcher.configure(parser)
    g = parser.add_argument_group("training (without --policy)")
    g.add_argument(
        "--episodes", type=int,
        help="training episodes (default 50, the paper's; the chain: 100 per h-alp-refine round)"
    )
    g.add_argument("--train-seed", type=int, default=0, help="training data seed")
    g.add_argument("--save-policy", metavar="PATH", help="save the trained policy here")


def trainer(args: argparse.Namespace):
    """The training callable :func:`agents.launcher.main` calls with a method name."""

    sets = dict(args.domain_params or [])  # every --set, read now (main then narrows the list)

    def train(method: str):
        t0 = time.perf_counter()
        ds = PAPER[domain_key(args.domain)]
        if method == "h-alp":  # the launcher's default: the domain's (h-alp-refine on the chain)
            method = ds.run_method
        # the env's parameters (--set n=8) train the policy too, so the two match
        kw = {"method": method, "seed": args.train_seed, **sets,
              "episodes": ds.run_episodes if args.episodes is None else args.episodes}
        policy = train_policy(args.domain, **kw)
        print(f"trained {policy.method} for {args.domain} in {time.perf_counter() - t0:.1f} s:"
              f" policy {policy.policy_id[:12]}", flush=True)
        if args.save_policy:
            print(f"saved {policy.save(args.save_policy)}", flush=True)
        return policy

    return train


def main(args: argparse.Namespace) -> int:
    train = trainer(args)  # training takes every --set (method settings too) ...
    try:  # ... the plant's env only the domain's parameters
        env, _, _ = split_overrides(args.domain, dict(args.domain_params or []))
    except ValueError as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    args.domain_params = list(env.items())
    return launcher.main(args, train=train)
