"""``hswarm swap --swarm NAME policy.npz``: hand a running plant a new policy, swapped in live.

One Zenoh query to the plant's ``hswarm/<swarm>/admin/swap`` queryable carries the artifact; the
plant verifies it, announces it to the agents and answers with the step from which it decides
(``--at-step``, default about one second of control periods ahead).  Every agent fetches and
verifies the new policy and switches at exactly that step; the plant accepts only bits under the
active id for each step, so no step is decided by two policies (``mixed_steps``).  The process
needs the same Zenoh access as any peer of the swarm: with a per-run secret (``hswarm run``'s
default) only processes that hold it can join, so swap through ``hswarm run --swap-policy``
there, or run the swarm with a configuration that admits this tool (``deploy/``).
"""

from __future__ import annotations

import argparse
import json
import sys

from agents import session, wire
from agents.options import ZenohOptions, add_arguments
from hswarm.artifact import PolicyError, load_policy


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("policy", help="the new policy file (an H policy or ensemble)")
    parser.add_argument("--swarm", required=True, help="the running swarm's name")
    parser.add_argument("--at-step", type=int, metavar="STEP",
                        help="the step from which the new policy decides (default: the plant "
                        "picks about one second of steps ahead)")
    parser.add_argument("--timeout", type=float, default=15.0,
                        help="seconds to wait for the plant's answer")
    add_arguments(parser, ZenohOptions)


def request_swap(z, swarm: str, blob: bytes, at_step: int | None = None,
                 timeout: float = 15.0) -> dict:
    """Send the artifact ``blob`` to the plant of ``swarm``; ``{policy_id, step}`` on success,
    ``RuntimeError`` with the plant's reason (or "no plant answered") otherwise."""
    sel = wire.admin_swap_key(wire.check_name(swarm, "--swarm"))
    if at_step is not None:
        sel += f"?at={int(at_step)}"
    last = f"no plant of swarm {swarm!r} answered on {wire.admin_swap_key(swarm)}"
    for reply in z.get(sel, payload=blob, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        why = reply.err.payload.to_bytes().decode(errors="replace")
        last = f"the plant refused the swap: {why}"
    raise RuntimeError(last)


def main(args: argparse.Namespace) -> int:
    try:
        pol = load_policy(args.policy)
        if getattr(args, "plane", None):  # one request, not one per plane (two swaps)
            raise ValueError("hswarm swap asks the plant once: give it --connect to any one "
                             "of the planes' routers instead of --plane")
        conf = session.config_from_args(args, "client")
    except (PolicyError, session.ConfigError, ValueError) as exc:
        print(f"hswarm swap: {exc}", file=sys.stderr)
        return 2
    z = None
    try:
        z = session.open_session(conf)
        got = request_swap(z, args.swarm, pol.to_bytes(), args.at_step, args.timeout)
    except (RuntimeError, ValueError, session.ConfigError) as exc:
        print(f"hswarm swap: {exc}", file=sys.stderr)
        return 1
    finally:
        if z is not None:
            session.close_within([z.close], what="hswarm swap's Zenoh session")
    print(f"swarm {args.swarm}: policy {got['policy_id'][:12]} decides from step {got['step']}")
    return 0
