"""``hswarm bench chaos``: a soak of random single faults on a realtime bicycle swarm.

One long :func:`agents.launcher.launch` run of the bicycle under ``--realtime`` (the 10 ms
clock), ``--replicas 3`` and two planes (``--routers 2``: two independent routers, every process
a client of both), during which one fault at a time, drawn from a seeded rng, hits the swarm:

* ``agent_kill``: SIGKILL of an agent, the same agent started again 0.5 s .. ``--down-s`` later;
  healed when its bits are accepted again (the plant's ``rejoins``);
* ``agent_freeze``: SIGSTOP of an agent, SIGCONT ``--freeze-ms`` (drawn) later; healed when it
  answers again (and, had the lease declared it dead, rejoined);
* ``router_kill``: SIGKILL of ``router0`` or ``router1``, restarted 0.5 s .. ``--down-s`` later;
  healed when every agent's liveliness token is back on that plane, as the plant sees it;
* ``loss_burst``: for ``--burst-s`` seconds one agent loses each step's answer with
  probability ``--burst-p``: at such a step it is stopped (SIGSTOP) for one control period and
  continued (SIGCONT) at the next, so that step's answer misses its gather window.  Under a
  realtime clock an answer that misses its window *is* a lost answer to the plant (it arrives
  as ``late_bits``); what this does not model is loss inside Zenoh (a TCP retransmission):
  the runtime's ``drop:AGENT:P`` is run-wide, there is no time-bounded drop yet;
* ``swap``: a live swap (``Plant.swap``) to the other of two H-ALP policies (trained with
  ``--train-seed`` and ``--train-seed + 1``), announced one second ahead; healed when it took
  effect and every agent answered under the new id.

Kills, freezes and router restarts are planned up front as the runtime's own ``--fault`` specs
(``RunOptions.fault``, applied by the launcher's ``FaultPlan``); bursts and swaps are driven from
``Hooks.on_step`` at their planned steps.  Each fault has a slot of ``--slot-s`` seconds: it
must heal before the next one starts.  Every fault's cost is measured over its slot (steps with
a held bit, bits decided by a replica, late bits, deadline steps, deaths, rejoins, agreement
with the centralised decision of the policy active at each step).

Verdict (exit status): 0 everything stayed up and came back; 3 the bicycle fell (the soak stops
there); 1 a fault could not be applied, did not heal before the next one (or the end), or a
process was not back at the end (an agent not alive / not answering, a plane without every
token, deaths without as many rejoins); 2 a bad option.  Results:
``OUT/<date>-seed<S>-<M>min.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.options import OptionError, Options, add_arguments, opt

DOMAIN = "bicycle"
KINDS = ("agent_kill", "agent_freeze", "router_kill", "loss_burst", "swap")
EXIT_FELL = 3
EXIT_FAILED = 1


@dataclass(frozen=True, kw_only=True)
class ChaosOptions(Options):
    """``hswarm bench chaos``: random single faults, one at a time, on a realtime bicycle with
    replicas and two planes."""

    minutes: float = 10.0
    """length of the soak in minutes of the realtime clock (6 000 bicycle steps a minute)"""
    seed: int = 1
    """seed of the fault draws (kinds, targets, durations) and of the env"""
    agents: int = opt(4, metavar="N")
    """agents (the bicycle's 16 dimensions in N groups); 4 is what 2 shared cores carried under
    --realtime with 3 copies and two planes (8 missed the 9 ms gather window with no fault)"""
    replicas: int = opt(3, metavar="K")
    """copies of every dimension (hswarm run --replicas)"""
    routers: int = opt(2, metavar="N")
    """routers started, every process a client of each (2: redundant planes)"""
    slot_s: float = 10.0
    """seconds each fault is given: applied, healed and settled before the next one"""
    warmup_s: float = 5.0
    """seconds without faults at the start (the baseline costs)"""
    kind: tuple[str, ...] = opt((), metavar="KIND")
    """fault kinds to draw from (repeatable; default all): agent_kill, agent_freeze,
    router_kill, loss_burst, swap"""
    victim: tuple[str, ...] = opt((), metavar="AGENT")
    """restrict the agent faults to these agents (repeatable; default every agent)"""
    down_s: float = 2.0
    """a killed agent or router is restarted after a time drawn in 0.5 .. DOWN_S seconds"""
    freeze_ms: float = 700.0
    """an agent freeze lasts a time drawn in 200 .. FREEZE_MS ms (the lease is 1 s)"""
    burst_p: float = 0.3
    """loss burst: the probability that a step's answer of the agent is lost"""
    burst_s: float = 3.0
    """loss burst: its length in seconds"""
    episodes: int = 50
    """training episodes of the two H-ALP policies"""
    train_seed: int = 0
    """the policies are trained with seeds TRAIN_SEED and TRAIN_SEED + 1"""
    policy: str | None = opt(None, metavar="FILE")
    """the first policy (instead of training it)"""
    swap_policy: str | None = opt(None, metavar="FILE")
    """the second policy, the swaps' other one (instead of training it)"""
    out: str = opt("results/chaos", metavar="DIR")
    """where the results go: DIR/<date>-seed<S>-<M>min.json and .md"""
    swarm: str = "chaos"
    """swarm name"""
    waiting: bool = False
    """do not keep the realtime clock: the plant waits up to 50 ms for a step's bits (the
    faults' mechanics without the CPU deadline; the soak proper is realtime)"""
    restart_nice: int | None = opt(None, metavar="N")
    """a restarted agent or router starts at this niceness and gets --nice once healed, so that
    its interpreter start-up and policy fetch (about a second of CPU) do not starve the running
    swarm's realtime loop (the 10-minute soak used 19 with --nice -10; above the other jobs'
    niceness the restart itself starves under load); default: --nice"""
    nice: int = opt(0, metavar="N")
    """run the soak's processes (the plant here; the agents and routers inherit it) at this
    niceness, e.g. -10 to give the realtime swarm priority over other jobs on a shared machine
    (a negative value needs root); 0 leaves it"""
    quiet: bool = False
    """no line per fault"""
    verbose: bool = opt(False, short="-v")
    """the runtime's log too"""

    def check(self) -> None:
        super().check()
        if not (self.minutes > 0 and np.isfinite(self.minutes)):
            raise OptionError(f"--minutes {self.minutes}: need a number > 0")
        if not 1 <= self.agents <= 16:
            raise OptionError(f"--agents {self.agents}: the bicycle takes 1..16")
        if not 1 <= self.replicas <= self.agents:
            raise OptionError(f"--replicas {self.replicas}: need 1..--agents")
        if not 0 <= self.routers <= 4:
            raise OptionError(f"--routers {self.routers}: use 0..4")
        for k in self.kind:
            if k not in KINDS:
                raise OptionError(f"--kind {k!r} is unknown: use one of {', '.join(KINDS)}")
        if "router_kill" in self.kinds and self.routers < 1:
            raise OptionError("--kind router_kill needs --routers 1 or more (or drop the kind)")
        names = [f"agent_{i}" for i in range(self.agents)]
        for v in self.victim:
            if v not in names:
                raise OptionError(f"--victim {v}: a {self.agents}-agent run has "
                                  f"agent_0..agent_{self.agents - 1}")
        if not self.down_s >= 0.5:
            raise OptionError(f"--down-s {self.down_s}: need >= 0.5")
        if not self.freeze_ms >= 200:
            raise OptionError(f"--freeze-ms {self.freeze_ms}: need >= 200")
        if not 0 < self.burst_p <= 1 or not self.burst_s > 0:
            raise OptionError("--burst-p needs (0, 1], --burst-s > 0")
        if not (-20 <= self.nice <= 19 and -20 <= (self.restart_nice or 0) <= 19):
            raise OptionError(f"--nice {self.nice}: use -20..19")
        if not self.warmup_s >= 1:
            raise OptionError(f"--warmup-s {self.warmup_s}: need >= 1")
        need = max(self.down_s + 3.0, self.burst_s + 1.0, 3.0)
        if not self.slot_s >= need:
            raise OptionError(f"--slot-s {self.slot_s}: a fault needs at least {need:g} s to "
                              "heal (--down-s + 3, --burst-s + 1)")
        if self.minutes * 60 < self.warmup_s + self.slot_s:
            raise OptionError(f"--minutes {self.minutes}: shorter than --warmup-s + one --slot-s")

    @property
    def kinds(self) -> tuple[str, ...]:
        return self.kind or KINDS

    @property
    def victims(self) -> list[str]:
        return list(self.victim) or [f"agent_{i}" for i in range(self.agents)]


def configure(parser: argparse.ArgumentParser) -> None:
    add_arguments(parser, ChaosOptions)


# ====================================================================== the plan
def plan(o: ChaosOptions, dt: float) -> list[dict]:
    """The faults of the soak, drawn from ``o.seed``: one per slot, each with its kind, target,
    step and parameters (and, for the launcher's kinds, its ``--fault`` specs)."""
    rng = np.random.default_rng(o.seed)
    total = steps_of(o, dt)
    slot, first = round(o.slot_s / dt), round(o.warmup_s / dt)
    n = (total - first) // slot
    routers = [f"router{r}" for r in range(o.routers)]
    out = []
    for i in range(n):
        at = first + i * slot + int(rng.integers(0, max(1, slot // 20)))
        kind = str(rng.choice(o.kinds))
        f: dict[str, Any] = {"id": i, "kind": kind, "step": at, "slot_end": first + (i + 1) * slot}
        if kind in ("agent_kill", "router_kill"):
            f["target"] = str(rng.choice(o.victims if kind == "agent_kill" else routers))
            f["down_s"] = round(float(rng.uniform(0.5, o.down_s)), 3)
            f["restart_step"] = at + max(1, round(f["down_s"] / dt))
            f["specs"] = [f"kill:{f['target']}@{at}", f"restart:{f['target']}@{f['restart_step']}"]
        elif kind == "agent_freeze":
            f["target"] = str(rng.choice(o.victims))
            f["ms"] = float(round(rng.uniform(200, o.freeze_ms)))
            f["specs"] = [f"freeze:{f['target']}@{at}+{f['ms']:g}"]
        elif kind == "loss_burst":
            f["target"] = str(rng.choice(o.victims))
            f["p"], f["burst_s"] = o.burst_p, o.burst_s
            f["end_step"] = at + round(o.burst_s / dt)
            f["seed"] = int(rng.integers(0, 2**31))
        else:
            f["target"] = "policy"
        out.append(f)
    return out


def steps_of(o: ChaosOptions, dt: float) -> int:
    return round(o.minutes * 60 / dt)


# ====================================================================== the on-step hook
COUNTERS = ("steps_with_held_bits", "held_bits", "decided_by_replica", "late_bits",
            "deadline_steps", "overrun_periods", "missing_bits", "deaths", "rejoins",
            "old_policy_bits")


def counters(plant) -> dict[str, int]:
    return {"steps_with_held_bits": plant.steps_uncovered, "held_bits": plant.held_bits,
            "decided_by_replica": plant.decided_by_replica, "late_bits": plant.late_bits,
            "deadline_steps": plant.deadline_steps, "overrun_periods": plant.overrun_periods,
            "missing_bits": int(sum(plant.missing.values())),
            "deaths": int(sum(plant.deaths.values())),
            "rejoins": int(sum(plant.rejoined.values())),
            "old_policy_bits": plant.old_policy_bits}


def plane_tokens(plant) -> list[int] | None:
    """Agents' liveliness tokens alive per plane, as the plant's merged subscriber counts them
    (None: one session, no planes)."""
    count = getattr(plant._live, "_count", None)
    return None if count is None else list(count)


class Chaos:
    """``Hooks.on_step``: applies the bursts and swaps at their steps, watches every fault heal,
    records the per-step state and bits (for agreement per window), stops the soak on a fall."""

    def __init__(self, faults: list[dict], policies: list, total: int, say,
                 nice: int = 0, restart_nice: int | None = None):
        self.faults, self.policies, self.total, self.say = faults, policies, total, say
        self.nice, self.restart_nice = nice, restart_nice
        self.i = -1  # index of the current fault (the last one started)
        self.states: list[np.ndarray] = []
        self.bits: list[np.ndarray] = []
        self.pol: list[int] = []
        self.prev_missing: dict[str, int] = {}
        self.stopped: int | None = None  # pid held by a loss burst
        self.burst_rng: np.random.Generator | None = None
        self.t_start: float | None = None
        self.fell_at: int | None = None
        self.end: dict | None = None
        self.errors: list[str] = []
        self.t0 = time.monotonic()
        self.pol_ids = [p.policy_id for p in policies]

    def _answered(self, plant, a: str) -> bool:
        return plant.missing[a] == self.prev_missing.get(a, 0)

    def _cont(self) -> None:
        if self.stopped is not None:
            try:
                os.kill(self.stopped, signal.SIGCONT)
            except ProcessLookupError:
                pass
            self.stopped = None

    def __call__(self, plant, procs) -> bool | None:
        k = plant.steps  # steps done; the state of the next step is the env's now
        self.bits.append(np.array(plant._last_bits, dtype=np.uint8))
        self.pol.append(self.pol_ids.index(plant.policy_id))
        self.states.append(np.array(plant.env.physical_state, dtype=float))
        try:
            self._faults(plant, procs, k)
        finally:
            self.prev_missing = dict(plant.missing)
        if plant.terminated:
            self.fell_at = k
            self._cont()
            self._close(plant, k)
            return False
        if k >= self.total:
            self._cont()
            self._close(plant, k)
            self.end = self._end_state(plant, procs)
        return None

    def _faults(self, plant, procs, k: int) -> None:
        nxt = self.i + 1
        if nxt < len(self.faults) and k >= self.faults[nxt]["step"]:
            self._close(plant, k)
            self.i = nxt
            f = self.faults[nxt]
            f.update(applied_step=k, before=counters(plant), healed=False,
                     t_applied_s=round(time.monotonic() - self.t0, 3))
            a = f["target"]
            if f["kind"] in ("agent_kill", "agent_freeze", "loss_burst"):
                f["rejoins_before"] = int(plant.rejoined[a])
                f["deaths_before"] = int(plant.deaths[a])
            self.t_start = time.monotonic()
            if f["kind"] in ("agent_kill", "router_kill"):
                self._known = _children()  # the restart is the child not in this set
            if f["kind"] == "loss_burst":
                self.burst_rng = np.random.default_rng(f["seed"])
                f["lost_steps"] = 0
                if a not in procs:
                    f["error"] = f"no process {a}"
            elif f["kind"] == "swap":
                other = self.policies[1 - self.pol_ids.index(plant.policy_id)]
                try:
                    f["swap_step"] = plant.swap(other, lead_steps=plant.swap_lead)
                    f["policy_id"] = other.policy_id
                except Exception as exc:  # PlantError: the swap could not be applied
                    f["error"] = f"{type(exc).__name__}: {exc}"
            if "error" in f:
                self.errors.append(f"fault {f['id']} {f['kind']} {a}: {f['error']}")
            if self.say:
                self.say(f"[{k}] fault {f['id']}: {f['kind']} {a}"
                         + (f" ({f['down_s']} s down)" if "down_s" in f else "")
                         + (f" ({f['ms']:g} ms)" if "ms" in f else ""))
        if self.i < 0:
            return
        f = self.faults[self.i]
        if f["kind"] == "loss_burst" and "error" not in f:
            self._cont()
            if k < f["end_step"] and self.burst_rng.random() < f["p"]:
                p = procs.get(f["target"])
                if p is not None and p.poll() is None:
                    os.kill(p.pid, signal.SIGSTOP)
                    self.stopped = p.pid
                    f["lost_steps"] += 1
        if (f["kind"] in ("agent_kill", "router_kill") and k >= f["restart_step"]
                and "restarted_pids" not in f):  # the launcher restarted it in this on_step
            f["restarted_pids"] = self._renice_new(self.restart_nice)
        if not f["healed"] and "error" not in f and self._healed(plant, f, k):
            f.update(healed=True, healed_step=k,
                     heal_s=round(time.monotonic() - self.t_start, 3))
            for pid in f.get("restarted_pids", ()):
                _setnice(pid, self.nice)
            if self.say:
                self.say(f"[{k}] fault {f['id']} healed after {f['heal_s']} s")

    def _renice_new(self, nice: int | None) -> list[int]:
        """The children of this process started since the last call (a restarted agent or
        router), set to ``nice``."""
        kids = _children()
        new = sorted(kids - getattr(self, "_known", kids))
        self._known = kids
        if nice is not None:
            for pid in new:
                _setnice(pid, nice)
        return new

    def _healed(self, plant, f: dict, k: int) -> bool:
        kind, a = f["kind"], f["target"]
        if kind == "agent_kill":
            if k < f["restart_step"] or plant.rejoined[a] <= f["rejoins_before"]:
                return False
            f["rejoin_step"] = k
            return True
        if kind == "router_kill":
            tokens = plane_tokens(plant)
            return (k > f["restart_step"] and tokens is not None
                    and tokens[int(a[6:])] >= len(plant.agents))
        if kind == "swap":
            return (bool(plant.policy_switches) and plant.policy_switches[-1]["step"]
                    == f.get("swap_step") and k > f["swap_step"]
                    and all(self._answered(plant, x) for x in plant.agents))
        # freeze, loss burst: the agent answers again and every death of it was rejoined
        over = (time.monotonic() - self.t_start >= f["ms"] / 1e3 if kind == "agent_freeze"
                else k > f["end_step"])
        died = plant.deaths[a] - f["deaths_before"]
        back = plant.rejoined[a] - f["rejoins_before"]
        return over and self._answered(plant, a) and back >= died

    def _close(self, plant, k: int) -> None:
        """End the current fault's window at step ``k`` (its cost: the counters' increase)."""
        if self.i < 0:
            if "baseline" not in self.__dict__:
                self.baseline = {"from_step": 1, "to_step": k, **counters(plant),
                                 "agreement": None}
            return
        f = self.faults[self.i]
        if "cost" in f:
            return
        after = counters(plant)
        f["window"] = [f["applied_step"], k]
        f["cost"] = {c: after[c] - f["before"][c] for c in COUNTERS}
        del f["before"]

    def _end_state(self, plant, procs) -> dict:
        return {"alive": {a: bool(plant.alive[a]) for a in plant.agents},
                "running": {a: p.poll() is None for a, p in procs.items()},
                "answered_last_step": {a: self._answered(plant, a) for a in plant.agents},
                "plane_tokens": plane_tokens(plant)}

    def agreement(self, lo: int, hi: int) -> float | None:
        """Steps ``lo <= k < hi`` (k >= 1) whose applied bits equal the centralised decision of
        the policy active at k, as a fraction."""
        lo, hi = max(lo, 1), min(hi, len(self.bits))
        if hi <= lo:
            return None
        S = np.asarray(self.states[lo - 1 : hi - 1])  # state of step k recorded after step k-1
        B = np.asarray(self.bits[lo:hi])
        P = np.asarray(self.pol[lo:hi])
        same = np.zeros(len(B), dtype=bool)
        for j, pol in enumerate(self.policies):
            m = P == j
            if m.any():
                same[m] = np.all(pol.select_batch(S[m]) == B[m], axis=1)
        return round(float(same.mean()), 6)


def _children() -> set[int]:
    """Pids of this process's children (from /proc)."""
    me, out = os.getpid(), set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat", "rb") as fh:
                    stat = fh.read()
            except OSError:
                continue
            if int(stat[stat.rindex(b")") + 2 :].split()[1]) == me:
                out.add(int(d))
    return out


def _setnice(pid: int, nice: int) -> None:
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
    except (ProcessLookupError, PermissionError):
        pass


# ====================================================================== verdict and tables
def verdict(out: dict) -> tuple[int, list[str]]:
    """``(exit status, reasons)``: why the soak did not pass (empty: it passed)."""
    reasons = []
    t = out["totals"]
    if not t["stayed_up"]:
        reasons.append(f"the bicycle FELL at step {t['steps']} of {out['planned_steps']}"
                       if t["fell_at"] is not None else
                       f"the soak ran {t['steps']} of {out['planned_steps']} steps")
    for f in out["faults"]:
        if "error" in f:
            reasons.append(f"fault {f['id']} ({f['kind']} {f['target']}) could not be applied: "
                           f"{f['error']}")
        elif "applied_step" in f and not f["healed"]:
            reasons.append(f"fault {f['id']} ({f['kind']} {f['target']} at step "
                           f"{f['applied_step']}) did not heal before "
                           + ("the next fault" if f["id"] + 1 < len(out["faults"]) else "the end"))
    for note in out["launcher_faults"]:
        if "error" in note:
            reasons.append(f"the launcher could not apply {note['fault']}: {note['error']}")
    if t["not_back"]:
        reasons.append(f"NOT BACK (died, no accepted answer since): {t['not_back']}")
    short = {a: (d, t["rejoins"].get(a, 0)) for a, d in t["deaths"].items()
             if d > t["rejoins"].get(a, 0)}
    if short:
        reasons.append(f"deaths without as many rejoins (deaths, rejoins): {short}")
    end = out.get("end")
    if t["stayed_up"] and end is not None:
        gone = sorted(a for a, ok in end["alive"].items() if not ok)
        dead = sorted(a for a, ok in end["running"].items() if not ok)
        if gone or dead:
            reasons.append(f"at the end, agents not alive {gone}, processes not running {dead}")
        tokens = end["plane_tokens"]
        if tokens is not None and min(tokens) < len(end["alive"]):
            reasons.append(f"at the end, a plane lacks tokens: {tokens} of {len(end['alive'])}")
    if out["summary"].get("mixed_steps"):
        reasons.append(f"mixed_steps {out['summary']['mixed_steps']}")
    code = EXIT_FELL if t["fell_at"] is not None else EXIT_FAILED if reasons else 0
    return code, reasons


def table(out: dict) -> str:
    o, t = out["options"], out["totals"]
    lines = [
        f"# hswarm bench chaos: seed {o['seed']}, {o['minutes']:g} min",
        "",
        f"`{out['command']}` — started {out['started']}, bicycle, {o['agents']} agents, "
        f"replicas {o['replicas']}, {o['routers']} routers (planes), "
        f"{'waiting (no clock)' if o['waiting'] else '`--realtime` (dt 10 ms)'}, "
        f"{out['load']['cores']} cores, niceness {out['load']['nice']}; load average before "
        f"{out['load']['before']}, after {out['load']['after']}.",
        "",
        f"**Verdict: {'PASS' if out['exit_status'] == 0 else 'FAIL'}** (exit "
        f"{out['exit_status']})" + ("" if not out["reasons"] else ": " + "; ".join(
            out["reasons"])),
        "",
        f"Totals: {t['steps']} steps ({t['seconds']:.0f} s), stayed up: {t['stayed_up']}, "
        f"faults {t['faults_applied']} applied / {t['faults_healed']} healed, agreement "
        f"{t['agreement']}, missing bits {t['missing_bits']}, held bits {t['held_bits']} "
        f"({t['steps_with_held_bits']} steps), decided by replica {t['decided_by_replica']}, late "
        f"bits {t['late_bits']}, deadline steps {t['deadline_steps']}, overrun periods "
        f"{t['overrun_periods']}, deaths {sum(t['deaths'].values())} / rejoins "
        f"{sum(t['rejoins'].values())}, not back {t['not_back'] or 'none'}; decision latency "
        f"p50 {t['latency_us']['p50']:.0f} us, p99 {t['latency_us']['p99']:.0f} us.",
        "",
        f"Baseline (steps {out['baseline']['from_step']}..{out['baseline']['to_step']}, no "
        f"fault): held-bit steps {out['baseline']['steps_with_held_bits']}, late bits "
        f"{out['baseline']['late_bits']}, deadline steps {out['baseline']['deadline_steps']}, "
        f"agreement {out['baseline']['agreement']}.",
        "",
        "| # | kind | target | step | detail | healed at (s) | held-bit steps | by replica | "
        "late bits | deadline steps | missing | deaths / rejoins | agreement |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in out["faults"]:
        if "applied_step" not in f:
            continue
        c = f.get("cost", {})
        detail = (f"down {f['down_s']} s" if "down_s" in f else f"{f['ms']:g} ms" if "ms" in f
                  else f"p {f['p']:g}, {f['burst_s']:g} s, {f.get('lost_steps', 0)} lost"
                  if f["kind"] == "loss_burst" else f"at {f.get('swap_step')}"
                  if f["kind"] == "swap" else "")
        healed = (f"{f['healed_step']} ({f['heal_s']:.2f})" if f["healed"] else
                  "ERROR" if "error" in f else "NOT HEALED")
        lines.append(
            f"| {f['id']} | {f['kind']} | {f['target']} | {f['applied_step']} | {detail} | "
            f"{healed} | {c.get('steps_with_held_bits')} | {c.get('decided_by_replica')} | "
            f"{c.get('late_bits')} | {c.get('deadline_steps')} | {c.get('missing_bits')} | "
            f"{c.get('deaths')} / {c.get('rejoins')} | {f.get('agreement')} |")
    return "\n".join(lines) + "\n"


# ====================================================================== main
def _policies(o: ChaosOptions) -> list:
    from hswarm.artifact import load_policy
    from hswarm.lab.paper import train_policy

    a = (load_policy(o.policy) if o.policy else
         train_policy(DOMAIN, "h-alp", episodes=o.episodes, seed=o.train_seed))
    b = (load_policy(o.swap_policy) if o.swap_policy else
         train_policy(DOMAIN, "h-alp", episodes=o.episodes, seed=o.train_seed + 1))
    if a.policy_id == b.policy_id:
        raise OptionError("--policy and --swap-policy are the same policy: a swap needs two")
    return [a, b]


def soak(o: ChaosOptions, say=None) -> dict:
    """Run the soak of ``o``; the results (with ``exit_status`` and ``reasons``)."""
    import envs
    from agents.launcher import launch
    from agents.options import Hooks, RunOptions

    dt = envs.domain(DOMAIN).dt
    total = steps_of(o, dt)
    faults = plan(o, dt)
    policies = _policies(o)
    specs = tuple(s for f in faults for s in f.get("specs", ()))
    run_opts = RunOptions(
        domain=DOMAIN, swarm=o.swarm, agents=o.agents, replicas=o.replicas, routers=o.routers,
        realtime=not o.waiting, steps=total, seed=o.seed, fault=specs, quiet=True, every=10**9,
        # one episode for the whole soak: the env truncates at the test length (30 000 steps
        # on the bicycle), and overrun periods step it too, so give it room
        domain_params=(("test_max_steps", 2 * total + 1000),))
    chaos = Chaos(faults, policies, total, say, o.nice, o.restart_nice)
    load_before = [round(x, 2) for x in os.getloadavg()]
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    t0 = time.monotonic()
    if say:
        say(f"hswarm bench chaos: {total} steps ({o.minutes:g} min realtime), {o.agents} agents,"
            f" replicas {o.replicas}, {o.routers} routers, {len(faults)} faults (seed {o.seed});"
            f" policies {policies[0].policy_id[:12]} / {policies[1].policy_id[:12]}; load "
            f"average {load_before}")
    old_nice = os.getpriority(os.PRIO_PROCESS, 0)
    if o.nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, o.nice)
        except PermissionError:
            raise OptionError(f"--nice {o.nice}: not permitted here (a negative niceness "
                              "needs root)") from None
    try:
        s = launch(run_opts, policies[0], Hooks(on_step=chaos, say=say))
    finally:
        if o.nice:
            os.setpriority(os.PRIO_PROCESS, 0, old_nice)
    seconds = time.monotonic() - t0
    base = getattr(chaos, "baseline", {"from_step": 1, "to_step": s["steps"],
                                       **{c: None for c in COUNTERS}})
    base["agreement"] = chaos.agreement(base["from_step"], base["to_step"])
    for f in faults:
        if "window" in f:
            f["agreement"] = chaos.agreement(*f["window"])
    fell = chaos.fell_at if chaos.fell_at is not None else (
        s["steps"] if s["terminated"] else None)
    totals = {
        "steps": s["steps"], "seconds": round(seconds, 1),
        "stayed_up": bool(not s["terminated"] and s["steps"] >= total),
        "fell_at": fell,
        "faults_planned": len(faults),
        "faults_applied": sum("applied_step" in f and "error" not in f for f in faults),
        "faults_healed": sum(bool(f.get("healed")) for f in faults),
        "agreement": s["agreement"], "agreement_recomputed": chaos.agreement(1, s["steps"]),
        **{k: s[k] for k in ("missing_bits", "held_bits", "decided_by_replica", "late_bits",
                             "deadline_steps", "overrun_periods", "deaths", "rejoins",
                             "not_back", "latency_us")},
        "steps_with_held_bits": s["steps_with_held_dimensions"],
        "swaps": len(s["policy_switches"]),
    }
    keep = ("agreement", "agreement_after_faults", "missing_by_agent", "late_bits",
            "deadline_steps", "mixed_steps", "old_policy_bits", "policy_switches", "events",
            "bus", "agent_exit_codes", "routers", "startup_s", "plant_cpu_us_per_step",
            "step_us", "dropped", "agent_to_agent_messages", "agent_to_agent_unknown",
            "authentication", "terminated", "truncated")
    out = {
        "bench": "chaos", "seed": o.seed, "options": o.as_dict(),
        "run_options": run_opts.as_dict(),
        "command": "hswarm " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["bench"] else
        f"hswarm bench chaos --minutes {o.minutes:g} --seed {o.seed}",
        "started": started, "planned_steps": total, "dt": dt,
        "policies": [{"policy_id": p.policy_id, "method": "h-alp", "episodes": o.episodes,
                      "seed": o.train_seed + i, "file": f} for i, (p, f) in
                     enumerate(zip(policies, (o.policy, o.swap_policy), strict=True))],
        "load": {"cores": os.cpu_count(), "before": load_before, "nice": o.nice,
                 "after": [round(x, 2) for x in os.getloadavg()]},
        "totals": totals, "baseline": base, "faults": faults,
        "launcher_faults": s["faults"], "end": chaos.end,
        "summary": {k: s.get(k) for k in keep},
    }
    out["exit_status"], out["reasons"] = verdict(out)
    return out


def output_path(o: ChaosOptions, suffix: str) -> Path:
    return Path(o.out) / f"{time.strftime('%Y-%m-%d')}-seed{o.seed}-{o.minutes:g}min{suffix}"


def main(args: argparse.Namespace | ChaosOptions) -> int:
    try:
        o = args if isinstance(args, ChaosOptions) else ChaosOptions.from_args(args)
        Path(o.out).mkdir(parents=True, exist_ok=True)
    except (OptionError, OSError) as exc:
        print(f"hswarm bench chaos: {exc}", file=sys.stderr)
        return 2
    logging.getLogger("hswarm").setLevel(logging.INFO if o.verbose else logging.ERROR)

    def say(m: str) -> None:
        if not o.quiet:
            print(m, file=sys.stderr, flush=True)

    try:
        out = soak(o, say)
    except OptionError as exc:
        print(f"hswarm bench chaos: {exc}", file=sys.stderr)
        return 2
    path = output_path(o, ".json")
    path.write_text(json.dumps(out, indent=1, default=str) + "\n")
    md = table(out)
    output_path(o, ".md").write_text(md)
    print(md)
    print(f"wrote {path} and {output_path(o, '.md')}")
    for r in out["reasons"]:
        print(f"hswarm bench chaos: {r}", file=sys.stderr)
    return int(out["exit_status"])
