"""A Zenoh router in Python (``mode: "router"``; no ``zenohd`` needed) for multi-host swarms.

Plant and agents on other hosts connect to it as clients (``deploy/zenoh/client.json5``).  Start
it with a configuration file (``deploy/zenoh/router.json5``, or ``secure-router.json5`` for
user/password authentication and per-agent access control); it runs until SIGTERM or Ctrl-C and
then closes its session.

``--write-secure-config PATH --swarm NAME --agents N`` writes a secure router configuration (and,
with ``--credentials FILE``, a demo password dictionary) instead of running.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

from agents import secure, session
from agents.options import ZenohOptions, add_arguments
from agents.process import watch_parent


def configure(parser: argparse.ArgumentParser) -> None:
    add_arguments(parser, ZenohOptions)
    parser.add_argument(
        "--write-secure-config",
        metavar="PATH",
        help="write a secure router config (user/password + access control) and exit",
    )
    parser.add_argument("--swarm", default="demo", help="swarm name for --write-secure-config")
    parser.add_argument(
        "--agents", type=int, default=16, help="number of agents for --write-secure-config"
    )
    parser.add_argument(
        "--credentials",
        metavar="FILE",
        help="with --write-secure-config: also write a demo user:password dictionary here",
    )
    parser.add_argument(
        "--exit-with-parent", action="store_true",
        help="stop (as on SIGTERM) when the parent process dies (hswarm run --routers sets "
        "this, so a router never outlives a killed launcher)")
    parser.add_argument(
        "--ready-file",
        metavar="PATH",
        help="write the router's Zenoh id to PATH once it listens (for scripts and tests)",
    )


class _Stop(Exception):
    pass


def _stop(signum, frame):  # noqa: ARG001
    raise _Stop()


def main(args: argparse.Namespace) -> int:
    if args.write_secure_config:
        try:
            names = secure.agent_names(args.agents)
            path = secure.write_secure_config(
                args.write_secure_config, args.swarm, names, dictionary_file="credentials.txt"
            )
        except (ValueError, OSError) as exc:
            print(f"hswarm router: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {path} for swarm {args.swarm!r} with {len(names)} agents")
        if args.credentials:
            secure.write_credentials(args.credentials, names)
            print(f"wrote demo credentials {args.credentials} (change the passwords)")
        return 0
    try:
        # with hswarm run --routers, the run's secret (from the environment) is required here
        # too; with --plane, the refusal of session.plane_configs (a router is one plane)
        conf, = session.configs_from_args(args, "router", user=session.RUN_USER)
        mode = json.loads(conf.get_json("mode"))
        if mode != "router":
            raise session.ConfigError(
                f"{args.zenoh_config} sets mode {mode!r}: a router config needs mode: \"router\""
            )
        z = session.open_session(conf)
    except session.ConfigError as exc:
        print(f"hswarm router: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _stop)
    if args.exit_with_parent:
        watch_parent(os.getppid())
    try:
        where = ", ".join(session.endpoints(conf, "listen")) or "(no listen endpoints)"
        print(f"hswarm router {z.zid()} listening on {where}", flush=True)
        if args.ready_file:
            with open(args.ready_file, "w") as fh:
                fh.write(str(z.zid()) + "\n")
        while True:
            time.sleep(0.5)
    except (_Stop, KeyboardInterrupt):
        pass
    finally:
        closed = session.close_within([z.close], what="the router's Zenoh session")
    print("hswarm router: closed" if closed else "hswarm router: stopped (close timed out)",
          flush=True)
    return 0
