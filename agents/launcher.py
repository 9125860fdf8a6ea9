"""``hswarm run <domain>``: train (or load) a policy, start one process per agent, run the plant.

The launcher process hosts the plant (:class:`agents.plant.Plant`) and starts every agent with
``subprocess`` (a fresh interpreter: a process forked after ``zenoh.open`` hangs), each fetching the
policy over the bus from the plant's queryable.  It shows live progress, stops every child on exit
or Ctrl-C (SIGTERM, then SIGKILL after a grace period), and ends with a summary table
(``--json PATH`` writes it).

``agent_to_agent_messages`` is measured from what the agents themselves received: every agent
reports on exit its received messages by key; a message on any key other than the state and
policy keys counts, and so does every state message beyond those the plant published (a state
from anyone else).  The plant's wildcard subscriber on ``hswarm/<swarm>/**`` separately counts
state messages it did not publish (``foreign_state``) and traffic on unexpected keys.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agents import session, wire
from agents.agent import REPORT_PREFIX, format_dims
from agents.plant import (
    AgentsMissing,
    Plant,
    PlantError,
    add_run_arguments,
    close_plant,
    parse_groups,
    progress_line,
    summary_table,
)

log = logging.getLogger("hswarm.run")

#: In ``--cfg`` values this placeholder becomes ``plant`` for the plant and the agent's name for
#: each agent, so one command line gives every process its own user name on a secure router.
WHO = "{who}"

#: Child processes must not start BLAS thread pools on a 2-core machine running 17 processes.
CHILD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class LaunchError(RuntimeError):
    """An agent process failed to start or died before joining (message has its stderr)."""


def agent_command(
    swarm: str,
    agent: str,
    dims,
    zenoh_args: list[str],
    policy_id: str | None = None,
    report: str | None = None,
    policy_file: str | None = None,
) -> list[str]:
    """The argv of one agent process (``python -m hswarm.cli agent ...``)."""
    cmd = [sys.executable, "-m", "hswarm.cli", "agent", "--swarm", swarm, "--agent", agent]
    cmd += ["--dims", format_dims(dims)]
    if policy_id:
        cmd += ["--policy-id", policy_id]
    if policy_file:
        cmd += ["--policy", policy_file]
    if report:
        cmd += ["--report", report]
    return cmd + ["--exit-with-parent", *zenoh_args]


def start_agents(
    swarm: str,
    groups: dict[str, tuple[int, ...]],
    zenoh_args: list[str],
    workdir: str | Path,
    policy_id: str | None = None,
    extra_args: list[str] | None = None,
) -> dict[str, subprocess.Popen]:
    """Start one agent process per group; stdout/stderr go to ``workdir/<agent>.log``."""
    env = dict(os.environ, **CHILD_ENV)
    procs: dict[str, subprocess.Popen] = {}
    workdir = Path(workdir)
    for agent, dims in groups.items():
        out = open(workdir / f"{agent}.log", "wb")  # noqa: SIM115 (closed by the child's exit)
        zargs = [a.replace(WHO, agent) for a in zenoh_args]
        cmd = agent_command(swarm, agent, dims, zargs, policy_id, str(workdir / f"{agent}.json"))
        cmd += list(extra_args or [])
        procs[agent] = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
        )
        out.close()
    return procs


def stop_agents(procs: dict[str, subprocess.Popen], grace: float = 5.0) -> dict[str, int]:
    """SIGTERM every child, wait up to ``grace`` s, SIGKILL the rest; return exit codes."""
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
    end = time.monotonic() + grace
    codes = {}
    for a, p in procs.items():
        try:
            codes[a] = p.wait(timeout=max(0.05, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            codes[a] = p.wait(timeout=5)
    return codes


def read_reports(workdir: str | Path, agents) -> dict[str, dict]:
    """The exit reports of the agents: the ``<agent>.json`` each wrote, else the report line of
    its log (an agent killed with SIGKILL writes no file); agents with neither are absent."""
    out = {}
    for a in agents:
        f = Path(workdir) / f"{a}.json"
        if f.is_file():
            with contextlib.suppress(ValueError):
                out[a] = json.loads(f.read_text())
        if a not in out:
            r = report_from_log(_tail(Path(workdir) / f"{a}.log", 5))
            if r is not None:
                out[a] = r
    return out


def report_from_log(text: str) -> dict | None:
    """The agent report line of an agent's output, if any."""
    for line in reversed(text.splitlines()):
        if line.startswith(REPORT_PREFIX):
            with contextlib.suppress(ValueError):
                return json.loads(line[len(REPORT_PREFIX) :])
    return None


def count_agent_to_agent(reports: dict[str, dict], swarm: str, states_sent: int) -> int:
    """Messages the agents received from anyone but the plant: on keys other than the state and
    policy keys, plus state messages beyond the ``states_sent`` the plant published."""
    skey, pkey = wire.state_key(swarm), wire.policy_key(swarm)
    total = 0
    for r in reports.values():
        got = r.get("received", {})
        total += sum(n for k, n in got.items() if k not in (skey, pkey))
        total += max(0, int(got.get(skey, 0)) - int(states_sent))
    return total


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no output)"


def wait_for_swarm(
    plant: Plant, procs: dict[str, subprocess.Popen], workdir: Path, timeout: float
) -> None:
    """Wait for every agent's liveliness; fail fast (with its output) if one exits."""
    end = time.monotonic() + timeout
    while True:
        plant.poll_liveliness()
        missing = [a for a in plant.agents if not plant.alive[a]]
        if not missing:
            return
        for a in missing:
            p = procs.get(a)
            if p is not None and p.poll() is not None:
                raise LaunchError(
                    f"agent {a} exited with code {p.returncode} before joining:\n"
                    + _tail(workdir / f"{a}.log")
                )
        if time.monotonic() > end:
            raise AgentsMissing(missing, plant.swarm, timeout)
        time.sleep(0.02)


def zenoh_args_for_agents(args: argparse.Namespace, endpoint: str | None) -> list[str]:
    """The Zenoh options the agent processes get (same file; connect to the plant)."""
    out: list[str] = []
    if getattr(args, "zenoh_config", None):
        out += ["--zenoh-config", args.zenoh_config]
    for c in getattr(args, "cfg", None) or []:
        out += ["--cfg", c]
    if getattr(args, "connect", None):
        for c in args.connect:
            out += ["--connect", c]
    elif endpoint:
        out += ["--connect", endpoint]
    return out


def run_swarm(
    domain: str,
    policy,
    groups=None,
    *,
    steps: int | None = None,
    swarm: str = "demo",
    deadline_ms: float = 50.0,
    realtime: bool = False,
    seed: int = 0,
    wait_timeout: float = 60.0,
    zenoh_config: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    cfg: list[str] | None = None,
    progress=None,
    every: int = 500,
    workdir: str | Path | None = None,
    on_step=None,
    warmup: int = 0,
    agent_args: list[str] | None = None,
    restart: bool = False,
    chunk_bytes: int = wire.CHUNK_BYTES,
    say=None,
) -> dict:
    """Run a whole swarm (plant here, agents as processes); return the summary dict.

    ``on_step(plant, procs)`` is called after every step (tests use it to kill, restart and
    inject); returning ``False`` ends the run.  ``procs`` maps agent names to their processes:
    replace an entry to have a restarted agent stopped at the end too.
    """
    ns = argparse.Namespace(zenoh_config=zenoh_config, listen=listen, connect=connect, cfg=cfg)
    endpoint = None
    if not zenoh_config and not listen and not connect:
        endpoint = f"tcp/127.0.0.1:{session.free_port()}"
        listen = [endpoint]
    elif listen:
        endpoint = listen[0].replace("0.0.0.0", "127.0.0.1")
    plant_cfg = [c.replace(WHO, "plant") for c in cfg or []]
    conf = session.make_config("plant", zenoh_config, listen, connect, plant_cfg)
    if endpoint is None:
        eps = session.endpoints(conf, "listen")
        endpoint = eps[0].replace("0.0.0.0", "127.0.0.1") if eps else None
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="hswarm-run-")
        workdir = tmp.name
    workdir = Path(workdir)
    z = session.open_session(conf)
    plant = None
    procs: dict[str, subprocess.Popen] = {}
    summary = None
    interrupted = False
    try:
        plant = Plant(
            z, swarm, domain, policy, groups,
            deadline_ms=deadline_ms, realtime=realtime, seed=seed, warmup=warmup,
            chunk_bytes=chunk_bytes,
        )
        n_steps = int(steps or plant.domain.test_max_steps)
        procs = start_agents(
            swarm, plant.groups, zenoh_args_for_agents(ns, endpoint), workdir, plant.policy_id,
            agent_args,
        )
        plant.procs = procs  # for on_step hooks
        t_wait = time.monotonic()
        if say is not None:
            say(
                f"swarm {swarm!r}: {len(procs)} agent processes for {plant.domain.name}, groups "
                f"{[format_dims(g) for g in plant.groups.values()]}; waiting for them to join"
            )
        wait_for_swarm(plant, procs, workdir, wait_timeout)
        startup = time.monotonic() - t_wait
        if say is not None:
            say(
                f"all {len(procs)} agents joined in {startup:.1f} s (each fetched policy "
                f"{plant.policy_id[:12]} over the bus); running {n_steps} steps"
            )
        summary = plant.run(n_steps, progress, every, restart=restart, on_step=on_step,
                            procs=procs)
        summary["startup_s"] = round(startup, 3)
    except KeyboardInterrupt:
        interrupted = True
        summary = plant.summary() if plant is not None else None
    finally:
        codes = shut_down(procs, plant, z)
    reports = read_reports(workdir, procs)
    if summary is not None:
        summary["agent_reports"] = reports
        summary["agent_exit_codes"] = codes
        summary["agent_to_agent_messages"] = count_agent_to_agent(
            reports, swarm, summary["messages"]["state"]
        )
        summary["interrupted"] = interrupted
    if tmp is not None:
        tmp.cleanup()
    if summary is None:
        raise KeyboardInterrupt
    return summary


def shut_down(procs: dict[str, subprocess.Popen], plant, z) -> dict[str, int]:
    """End a run: stop the agent processes (their exit codes), close the plant and its session."""
    codes = stop_agents(procs) if procs else {}
    close_plant(plant, z)
    return codes


# ====================================================================== CLI
def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("domain", help="domain name: bicycle, pendulum, double_integrator")
    parser.add_argument("--policy", metavar="FILE", help="use this policy instead of training")
    parser.add_argument(
        "--episodes", type=int, help="training episodes (default: the paper's for the domain)"
    )
    parser.add_argument("--train-seed", type=int, default=0, help="training data seed")
    parser.add_argument("--save-policy", metavar="PATH", help="save the trained policy here")
    parser.add_argument(
        "--coordination", choices=("h", "sequential", "central"), default="h",
        help="h: every agent decides at once (H policy); sequential: a P&L-2011 TreePolicy, "
        "one group of levels per agent in a chain; central: one process decides every bit "
        "(docs/coordination.md)",
    )
    add_run_arguments(parser)
    session.add_arguments(parser)


def train(domain: str, episodes: int | None, seed: int, method: str = "h-alp"):
    """``method`` (H-ALP; ``pl-2011`` for a TreePolicy) with the paper's settings for ``domain``
    (``hswarm.lab.paper.train_policy``)."""
    try:
        from hswarm.lab.paper import train_policy
    except ImportError as exc:
        raise PlantError(
            f"training is not available in this build ({exc}): pass --policy FILE"
        ) from None
    kw = {"method": method, "seed": seed}
    if episodes is not None:
        kw["episodes"] = episodes
    return train_policy(domain, **kw)


def main(args: argparse.Namespace) -> int:
    from agents.coordination import check_policy, load_policy, run_coordinated
    from hswarm.policy import PolicyFormatError

    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    mode = getattr(args, "coordination", "h")
    try:
        groups = parse_groups(args.groups, args.agents)
        session.make_config(
            "plant",
            args.zenoh_config,
            args.listen,
            args.connect,
            [c.replace(WHO, "plant") for c in args.cfg or []],
        )
        if args.policy:
            policy = load_policy(args.policy)
            print(f"policy {policy.policy_id[:12]} from {args.policy}", flush=True)
        else:
            t0 = time.perf_counter()
            method = "pl-2011" if mode == "sequential" else "h-alp"
            policy = train(args.domain, args.episodes, args.train_seed, method)
            print(
                f"trained {policy.method} for {args.domain} in {time.perf_counter() - t0:.1f} s:"
                f" policy {policy.policy_id[:12]}",
                flush=True,
            )
            if args.save_policy:
                print(f"saved {policy.save(args.save_policy)}", flush=True)
        check_policy(policy, mode)
        if mode != "h" and (args.zenoh_config or args.connect):
            raise ValueError(
                f"--coordination {mode} runs on the embedded loopback star only: drop "
                "--zenoh-config/--connect (or use --coordination h)"
            )
    except (PolicyFormatError, session.ConfigError, PlantError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    progress = None if args.quiet else (lambda p: print(progress_line(p), flush=True))
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops the swarm like Ctrl-C does
    try:
        if mode != "h":
            summary = run_coordinated(
                args.domain, policy, groups, mode=mode,
                steps=args.steps, swarm=args.swarm, deadline_ms=args.deadline_ms,
                realtime=args.realtime, seed=args.seed, wait_timeout=args.wait_timeout,
                listen=args.listen, cfg=args.cfg, progress=progress,
                say=lambda m: print(m, flush=True),
            )
        else:
            summary = run_swarm(
                args.domain, policy, groups,
                steps=args.steps, swarm=args.swarm, deadline_ms=args.deadline_ms,
                realtime=args.realtime, seed=args.seed, wait_timeout=args.wait_timeout,
                zenoh_config=args.zenoh_config, listen=args.listen, connect=args.connect,
                cfg=args.cfg, progress=progress, say=lambda m: print(m, flush=True),
            )
    except (PlantError, LaunchError, session.ConfigError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    print(summary_table(summary), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {args.json}", flush=True)
    return 130 if summary["interrupted"] else 0
