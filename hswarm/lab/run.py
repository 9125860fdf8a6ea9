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
from dataclasses import dataclass

from agents import launcher
from agents.options import Options, add_arguments, opt
from hswarm.lab.paper import PAPER, domain_key, split_overrides, train_policy


@dataclass(frozen=True, kw_only=True)
class TrainOptions(Options):
    """How ``hswarm run`` trains when no ``--policy FILE`` is given."""

    episodes: int | None = opt(None, group="training (without --policy)")
    """training episodes (default 50, the paper's; the chain: 100 per h-alp-refine round)"""
    train_seed: int = opt(0, group="training (without --policy)")
    """training data seed"""
    save_policy: str | None = opt(None, metavar="PATH", group="training (without --policy)")
    """save the trained policy here"""


def configure(parser: argparse.ArgumentParser) -> None:
    launcher.configure(parser)
    add_arguments(parser, TrainOptions)


def trainer(args: argparse.Namespace):
    """The training callable :func:`agents.launcher.main` calls with a method name."""

    sets = dict(args.domain_params or [])  # every --set, read now (main then narrows the list)
    topts = TrainOptions.from_args(args)

    def train(method: str):
        t0 = time.perf_counter()
        ds = PAPER[domain_key(args.domain)]
        if method == "h-alp":  # the launcher's default: the domain's (h-alp-refine on the chain)
            method = ds.run_method
        # the env's parameters (--set n=8) train the policy too, so the two match
        kw = {"method": method, "seed": topts.train_seed, **sets,
              "episodes": ds.run_episodes if topts.episodes is None else topts.episodes}
        policy = train_policy(args.domain, **kw)
        print(f"trained {policy.method} for {args.domain} in {time.perf_counter() - t0:.1f} s:"
              f" policy {policy.policy_id[:12]}", flush=True)
        if topts.save_policy:
            print(f"saved {policy.save(topts.save_policy)}", flush=True)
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
