"""Faults on a live swarm: an agent killed and restarted; garbage and wrong-step messages."""

from __future__ import annotations

import os
import subprocess
import time

import msgpack
import pytest
import zenoh
from swarm_helpers import bicycle_policy_file, central_reward, wait_until_heard

from agents import session, wire
from agents.launcher import CHILD_ENV, agent_command, count_agent_to_agent, run_swarm


@pytest.fixture(scope="module")
def bike(tmp_path_factory):
    from hswarm.policy import HPolicy

    return HPolicy.load(bicycle_policy_file(tmp_path_factory))


@pytest.mark.timeout(150)
def test_killed_agent_is_seen_dead_its_bits_held_and_its_restart_rejoins(bike, tmp_path) -> None:
    port = session.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    victim, swarm = "agent_3", "kill4"
    seen: dict[str, int | None] = dict.fromkeys(
        ("killed", "death_seen", "restarted", "rejoined", "missing_at_rejoin")
    )
    logs = []

    def hook(plant, procs) -> bool:
        k = plant.steps
        if seen["killed"] is None and k == 150:
            procs[victim].kill()  # SIGKILL: no goodbye, only the liveliness token disappears
            procs[victim].wait(10)
            seen["killed"] = k
        elif seen["killed"] is not None and seen["death_seen"] is None:
            if plant.deaths[victim] == 1:
                seen["death_seen"] = k
        elif seen["death_seen"] is not None and seen["restarted"] is None:
            if k >= seen["death_seen"] + 50:
                log = open(tmp_path / "restart.log", "wb")  # noqa: SIM115
                logs.append(log)
                cmd = agent_command(
                    swarm, victim, plant.groups[victim], ["--connect", endpoint],
                    plant.policy_id, str(tmp_path / f"{victim}.json"),
                )
                procs[victim] = subprocess.Popen(
                    cmd, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, **CHILD_ENV)
                )
                seen["restarted"] = k
        elif seen["restarted"] is not None and seen["rejoined"] is None:
            if plant.alive[victim]:
                seen["rejoined"] = k
                seen["missing_at_rejoin"] = plant.missing[victim]
        elif seen["rejoined"] is not None and k >= seen["rejoined"] + 150:
            return False
        time.sleep(0.002)  # paced (not --realtime: the plant must wait for every live agent)
        return True

    try:
        s = run_swarm(
            "bicycle", bike, 4, steps=5000, swarm=swarm, listen=[endpoint], deadline_ms=1000,
            on_step=hook, workdir=tmp_path,
            chunk_bytes=4000,  # the ~14 kB policy travels in 4 chunks to every (re)started agent
            auth=False,  # the test restarts the agent itself, without the run's secret
        )
    finally:
        for log in logs:
            log.close()
    assert None not in seen.values(), (seen, (tmp_path / "restart.log").read_text())
    # the plant kept stepping through the death and after the rejoin
    assert s["steps"] >= seen["rejoined"] + 150 and seen["death_seen"] > seen["killed"]
    assert s["terminated"] is False
    assert s["deaths"] == {victim: 1} and s["rejoins"] == {victim: 1}
    kinds = [(e["agent"], e["event"]) for e in s["events"]]
    assert (victim, "death") in kinds and (victim, "rejoin") in kinds
    # its bits were missing (held) from the kill until the rejoin, and only then
    held = s["missing_by_agent"].get(victim, 0)
    assert held >= seen["restarted"] - seen["killed"]
    assert held == seen["missing_at_rejoin"]
    assert {a: n for a, n in s["missing_by_agent"].items() if a != victim} == {}
    assert s["missing_bits"] == held
    # the restarted process fetched the policy and answered the states after its rejoin
    rep = s["agent_reports"][victim]
    assert rep["policy_id"] == bike.policy_id
    n_chunks = -(-len(bike.to_bytes()) // 4000)
    assert n_chunks >= 3 and rep["received"][wire.policy_key(swarm)] == n_chunks
    assert s["policy_requests"] == 5 * n_chunks  # 4 agents + the restarted one
    assert rep["states_answered"] >= 150 and rep["stopped_by"] == "signal"


def _bits(swarm, step, agent, dims, bits, pid) -> bytes:
    m = tuple(1.0 if (bits >> k) & 1 else -1.0 for k in range(len(dims)))  # consistent bits
    return wire.Bits(swarm, step, agent, tuple(dims), bits, m, pid, time.time_ns()).encode()


@pytest.mark.timeout(120)
def test_garbage_and_wrong_step_messages_are_counted_and_change_nothing(bike) -> None:
    port = session.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    swarm, steps = "junk2", 600
    other_pid = "0" * 64
    injected: dict[str, int] = {}
    ctx: dict = {}

    def put(cause: str, key: str, payload: bytes) -> None:
        ctx["z"].put(key, payload)
        injected[cause] = injected.get(cause, 0) + 1

    def hook(plant, procs) -> bool:
        k = plant.steps
        if k == 1:
            ctx["z"] = session.open_session(session.make_config("agent", connect=[endpoint]))
            wait_until_heard(ctx["z"], wire.bits_key(swarm, "agent_0"))  # the plant's `**`
        if 20 <= k < steps - 50 and k % 10 == 0:
            g0, g1 = plant.groups["agent_0"], plant.groups["agent_1"]
            b0, b1 = wire.bits_key(swarm, "agent_0"), wire.bits_key(swarm, "agent_1")
            flip = (1 << len(g0)) - 1  # the opposite of whatever agent_0 decides
            put("malformed", b0, b"\x00\xffnot msgpack at all")
            put("malformed", b1, msgpack.packb([1, 2, 3]))
            put("version", b0, msgpack.packb({"v": 99, "swarm": swarm}))
            put("wrong_step", b1, _bits(swarm, k + 1000, "agent_1", g1, 0, plant.policy_id))
            put("late", b0, _bits(swarm, k - 3, "agent_0", g0, flip, plant.policy_id))
            put("wrong_policy", b0, _bits(swarm, k, "agent_0", g0, flip, other_pid))
            put("agent_mismatch", b1, _bits(swarm, k, "agent_0", g0, flip, plant.policy_id))
            put("wrong_dims", b0, _bits(swarm, k, "agent_0", g1, 0, plant.policy_id))
            put("unknown_agent", wire.bits_key(swarm, "intruder"), _bits(
                swarm, k, "intruder", g0, 0, plant.policy_id))
            put("unexpected_key", f"hswarm/{swarm}/chatter/agent_0", b"hello agent_1")
            # on the state key the injector reaches the agents themselves
            put("state_malformed", wire.state_key(swarm), b"\x93not a state")
            put("state_wrong_policy", wire.state_key(swarm), wire.State(
                swarm, k, time.time_ns(), (0.5, 0.0, 0.0, 0.0), other_pid).encode())
        return True

    try:
        s = run_swarm("bicycle", bike, 2, steps=steps, swarm=swarm, listen=[endpoint],
                      deadline_ms=5000, on_step=hook,
                      auth=False)  # an open star: the injector must get in to be counted
    finally:
        if "z" in ctx:
            ctx["z"].close()
    n = injected["malformed"] // 2
    assert n >= 50
    # counted, per cause, exactly
    d = s["dropped"]
    assert d["malformed"] == 2 * n and d["version"] == n and d["wrong_step"] == n
    assert d["wrong_policy"] == n and d["agent_mismatch"] == n and d["wrong_dims"] == n
    assert d["unknown_agent"] == n and d["unexpected_key"] == n
    assert d["foreign_state"] == 2 * n
    assert s["late_bits"] == n
    assert s["invalid_messages"] == sum(d.values()) == 11 * n
    assert s["unexpected_keys"] == {f"hswarm/{swarm}/chatter/agent_0": n}
    # and nothing changed: same decisions, same trajectory as the centralised policy
    assert s["agreement"] == 1.0 and s["missing_bits"] == 0 and s["steps"] == steps
    ref_total, _ = central_reward(bike, steps)
    assert s["total_reward"] == pytest.approx(ref_total, abs=1e-5)
    # the agents heard none of it: in the loopback star they connect only to the plant and a
    # peer does not route, so even the forged states reached the plant alone
    for rep in s["agent_reports"].values():
        assert set(rep["received"]) == {wire.state_key(swarm), wire.policy_key(swarm)}
        assert rep["received"][wire.state_key(swarm)] == steps
        assert rep["dropped"] == {} and rep["states_answered"] == steps
    assert s["agent_to_agent_messages"] == 0


def test_agent_to_agent_count_is_a_measurement() -> None:
    """Counted by key and by step, never netted against missed states; agents without an exit
    report (or without a per-step record) are unknown, not zero."""
    sw = "m"
    sk, pk = wire.state_key(sw), wire.policy_key(sw)

    def rep(n, ranges, **kw):
        return {"received": {sk: n, pk: 1, **kw.pop("extra", {})},
                "state_steps": {"ranges": ranges, "repeated": kw.get("repeated", 0),
                                "beyond": 0, "foreign": kw.get("foreign", 0)}}

    clean = {"a": rep(10, [[0, 9]])}
    assert count_agent_to_agent(clean, sw, 10, ["a"]) == (0, [])
    # a missed 3 real states (3-5) and heard 3 forged ones, copies of steps it had: the old
    # netting max(0, received - sent) said 0; by step they are 3
    netted = {"a": rep(10, [[0, 2], [6, 9]], repeated=3)}
    assert count_agent_to_agent(netted, sw, 10, ["a"]) == (3, [])
    chatty = {
        "a": rep(12, [[0, 9], [20, 21]]),  # 2 states of steps the plant never published
        "b": rep(9, [[0, 8]], foreign=1, extra={"hswarm/m/bits/a": 3}),  # heard a's bits
        "c": {"received": {sk: 10}},  # no per-step record (the echo floor): unknown
    }
    assert count_agent_to_agent(chatty, sw, 10, ["a", "b", "c", "d"]) == (6, ["c", "d"])


@pytest.mark.timeout(120)
def test_frozen_agent_is_declared_dead_by_the_lease_and_rejoins_when_thawed(bike) -> None:
    """SIGSTOP: no goodbye and an open socket; only the 1 s link lease can tell. SIGCONT: the
    session recovers and the same process rejoins."""
    import signal

    victim, seen = "agent_1", {}

    def hook(plant, procs) -> bool:
        k = plant.steps
        if k == 50 and "stopped" not in seen:
            os.kill(procs[victim].pid, signal.SIGSTOP)
            seen["stopped"] = k
        elif "stopped" in seen and "dead" not in seen and plant.deaths[victim]:
            seen["dead"] = k
            os.kill(procs[victim].pid, signal.SIGCONT)
        elif "dead" in seen and "back" not in seen and plant.alive[victim]:
            seen["back"] = k
            seen["missing"] = plant.missing[victim]
        elif "back" in seen and k >= seen["back"] + 50:
            return False
        return True

    # 4 agents: agent_1 holds dims 4-7, whose bits never change in this policy -- under
    # --realtime the bicycle's clock runs through the ~1 s until the lease expires, and a frozen
    # holder of a moving bit (0 or 13) would bring it down, as it would a real bicycle
    s = run_swarm("bicycle", bike, 4, steps=5000, swarm="frozen", deadline_ms=50,
                  realtime=True, on_step=hook)
    assert set(seen) == {"stopped", "dead", "back", "missing"}, seen
    assert s["deaths"] == {victim: 1} and s["rejoins"] == {victim: 1}
    assert s["missing_by_agent"][victim] == seen["missing"] >= seen["dead"] - seen["stopped"]
    assert s["agent_reports"][victim]["states_answered"] >= s["steps"] - seen["missing"] - 5
    assert s["terminated"] is False


# ---------------------------------------------------------------------- replicas and --fault
def test_replica_placement_and_fault_specs() -> None:
    from agents.launcher import Fault, parse_fault
    from agents.plant import replica_groups

    primary = {f"agent_{i}": (2 * i, 2 * i + 1) for i in range(4)}
    g = replica_groups(primary, 3)
    assert g["agent_0"] == (0, 1, 6, 7, 4, 5)  # its own group, then the 2 agents before it
    for dims in g.values():
        assert len(set(dims)) == len(dims)  # no agent holds a dimension twice
    for j in range(8):
        assert sum(j in dims for dims in g.values()) == 3  # k copies on k different agents
    assert replica_groups(primary, 1) == primary
    for k in (0, 5):
        with pytest.raises(ValueError, match="--replicas"):
            replica_groups(primary, k)
    assert parse_fault("kill:agent_0@1000") == Fault("kill", "agent_0", 1000)
    assert parse_fault("freeze:agent_3@5+250") == Fault("freeze", "agent_3", 5, 250.0)
    for bad in ("kill:agent_0", "boom:agent_0@3", "kill:a/b@3", "freeze:agent_1@3", "kill:x@-1"):
        with pytest.raises(ValueError, match="--fault"):
            parse_fault(bad)


@pytest.mark.timeout(150)
def test_replicas_survive_the_death_of_the_deciding_agent(bike) -> None:
    """In the trained bicycle policy dimension 0 decides (its bit moves); agent_0 holds it.
    With 2 copies per dimension the plant decides dimension 0 from agent_1's copy after
    agent_0 is killed, and the bicycle stays up with the centralised decisions; restarted, agent_0
    rejoins. With 1 copy the same kill brings the bicycle down and the summary says so."""
    from agents.launcher import parse_fault, run

    faults = [parse_fault("kill:agent_0@150"), parse_fault("restart:agent_0@400")]
    s = run("h", "bicycle", bike, 8, steps=900, swarm="rep2", deadline_ms=1000, replicas=2,
            faults=faults)
    assert s["steps"] == 900 and s["terminated"] is False
    assert [f["fault"] for f in s["faults"]] == ["kill:agent_0@150", "restart:agent_0@400"]
    assert s["agreement_after_faults"] >= 0.999 and s["agreement"] >= 0.999
    assert s["held_bits"] == 0 and s["steps_with_held_dimensions"] == 0
    assert s["decided_by_replica"] >= 2 * 200  # agent_0's two dims, from the kill to the rejoin
    assert s["deaths"] == {"agent_0": 1} and s["rejoins"] == {"agent_0": 1}
    assert s["replicas"] == 2 and len(s["groups"]["agent_0"]) == 4
    # liveliness is watched during the wait: the death ends the wait, not the 1 s deadline
    assert s["deadline_steps"] == 0 and s["latency_us"]["max"] < 500_000

    one = run("h", "bicycle", bike, 8, steps=900, swarm="rep1", deadline_ms=1000,
              faults=[parse_fault("kill:agent_0@150")])
    assert one["terminated"] is True and one["steps"] < 900  # it fell
    assert one["held_bits"] >= 2 * (one["steps"] - 151) and one["decided_by_replica"] == 0
    assert one["agreement_after_faults"] < 0.999


def test_bad_fault_and_replica_options_are_clear_errors(tmp_path_factory) -> None:
    from swarm_helpers import hswarm

    bike = str(bicycle_policy_file(tmp_path_factory))
    for extra, msg in ((["--fault", "boom"], "--fault 'boom' is invalid"),
                       (["--fault", "kill:agent_9@5"], "does not start"),
                       (["--replicas", "5"], "--replicas 5 is invalid with 4 agents")):
        r = hswarm("run", "bicycle", "--policy", bike, "--agents", "4", "--steps", "10",
                   "--listen", f"tcp/127.0.0.1:{session.free_port()}", *extra, timeout=60)
        assert r.returncode == 2 and msg in r.stderr, r.stdout + r.stderr
        assert "Traceback" not in r.stderr


@pytest.mark.timeout(90)
def test_gather_first_steps_once_every_dimension_has_a_copy(bike) -> None:
    """--gather first with 2 copies: every step decided (nothing held), the same decisions as
    the centralised policy, and the copies it did not wait for arrive late, never as missing."""
    from agents.launcher import run

    s = run("h", "bicycle", bike, 4, steps=400, swarm="first2", deadline_ms=5000, replicas=2,
            gather="first")
    assert s["gather"] == "first" and s["steps"] == 400 and s["terminated"] is False
    assert s["agreement"] == 1.0 and s["held_bits"] == 0 and s["missing_bits"] == 0
    assert s["late_bits"] <= s["not_waited_for"]
    assert s["messages"]["bits"] <= 4 * 400  # each agent answers each state once


@pytest.mark.timeout(120)
def test_drop_delay_and_flip_faults_cost_what_they_say(bike) -> None:
    from agents.launcher import parse_fault, run

    # an agent that drops half its answers: with 2 copies and --gather first nothing is held
    s = run("h", "bicycle", bike, 4, steps=300, swarm="dropf", deadline_ms=2000, replicas=2,
            gather="first", faults=[parse_fault("drop:agent_0:0.5")])
    dropped = s["agent_reports"]["agent_0"]["dropped_by_fault"]
    assert 90 <= dropped <= 210 and s["faults"] == [{"fault": "drop:agent_0:0.5", "step": 0}]
    assert s["held_bits"] == 0 and s["agreement"] == 1.0 and s["agreement_after_faults"] == 1.0
    # wrong bits at the plant: about P of all received decisions flipped, and counted
    f = run("h", "bicycle", bike, 4, steps=300, swarm="flipf", deadline_ms=2000,
            faults=[parse_fault("flip:0.02")])
    assert 40 <= f["flipped_bits"] <= 170  # 0.02 x 16 dims x <= 300 steps
    assert f["agreement"] < 1.0
    # a slow agent: every decision waits for it
    d = run("h", "bicycle", bike, 2, steps=60, swarm="delayf", deadline_ms=2000,
            faults=[parse_fault("delay:agent_1:20")])
    assert d["latency_us"]["p50"] >= 20_000 and d["missing_bits"] == 0


@pytest.mark.timeout(120)
def test_by_default_a_rogue_local_peer_cannot_join_the_run(bike, tmp_path) -> None:
    """The default loopback star carries a per-run secret: a local process without it connects
    to the plant's port and puts on every swarm key (forged bits for the agent that decides,
    forged states, a forged deadline, garbage), subscribes to the state key and queries the
    policy — and none of it reaches anybody, nor does it hear anything."""
    port = session.free_port()
    endpoint, swarm, steps = f"tcp/127.0.0.1:{port}", "locked", 400
    ctx: dict = {"puts": 0, "heard": 0, "replies": 0}

    def hook(plant, procs) -> bool:
        k = plant.steps
        if k == 1:
            z = ctx["z"] = session.open_session(session.make_config("agent", connect=[endpoint]))
            ctx["sub"] = z.declare_subscriber(wire.state_key(swarm),
                                              lambda _s: ctx.__setitem__("heard", ctx["heard"] + 1))
        if 10 <= k < steps - 20 and k % 5 == 0:
            z = ctx["z"]
            g0 = plant.groups["agent_0"]
            flip = (1 << len(g0)) - 1
            for key, payload in (
                (wire.bits_key(swarm, "agent_0"), _bits(swarm, k, "agent_0", g0, flip,
                                                        plant.policy_id)),
                (wire.state_key(swarm), wire.State(swarm, k, 1, (0.3, 0.0, 0.0, 0.0),
                                                   plant.policy_id).encode()),
                (f"hswarm/{swarm}/bits/_deadline", msgpack.packb([b"x" * 8, k])),
                (f"hswarm/{swarm}/chatter", b"garbage"),
            ):
                z.put(key, payload, allowed_destination=zenoh.Locality.REMOTE)  # not to itself
                ctx["puts"] += 1
            ctx["replies"] += sum(1 for r in z.get(wire.policy_key(swarm), timeout=0.05)
                                  if r.ok is not None)
        return True

    try:
        s = run_swarm("bicycle", bike, 2, steps=steps, swarm=swarm, listen=[endpoint],
                      deadline_ms=5000, on_step=hook, workdir=tmp_path)
    finally:
        if "z" in ctx:
            ctx["z"].close()
    assert s["authentication"].startswith("per-run secret")
    assert not list(tmp_path.glob(".zenoh-users*"))  # the secret does not outlive the run
    assert ctx["puts"] >= 200 and ctx["heard"] == 0 and ctx["replies"] == 0
    assert s["dropped"] == {} and s["invalid_messages"] == 0 and s["foreign_state"] == 0
    assert s["agreement"] == 1.0 and s["steps"] == steps and s["terminated"] is False
    for rep in s["agent_reports"].values():
        assert rep["dropped"] == {} and rep["states_answered"] == steps
    assert s["agent_to_agent_messages"] == 0


@pytest.mark.timeout(150)
def test_fallback_decides_the_dimensions_of_a_dead_agent_and_says_how(bike) -> None:
    """One copy per dimension, agent_0 (whose dimension 0 moves) killed: with --fallback hold
    the bicycle falls (exit status 3's case); with --fallback central the plant decides those
    dimensions itself, the bicycle stays up, and the summary reports the degraded mode; with
    zero the neutral action's bits stand in, counted the same way."""
    from agents.launcher import parse_fault, run
    from agents.plant import summary_table

    kill = [parse_fault("kill:agent_0@150")]
    runs = {fb: run("h", "bicycle", bike, 8, steps=700, swarm=f"fb{fb}", deadline_ms=1000,
                    faults=kill, fallback=fb) for fb in ("hold", "central", "zero")}
    hold, central, zero = runs["hold"], runs["central"], runs["zero"]
    assert hold["terminated"] is True and hold["degraded"] is False
    assert central["terminated"] is False and central["steps"] == 700
    assert central["degraded"] is True and central["fallback"] == "central"
    assert central["held_bits"] >= 2 * (700 - 160)  # agent_0's 2 dims, every step after death
    assert central["agreement_after_faults"] >= 0.999  # the plant's decision is the policy's
    assert "DEGRADED" in summary_table(central) and "DEGRADED" not in summary_table(hold)
    assert zero["fallback"] == "zero" and zero["held_bits"] >= 2 * (zero["steps"] - 160)
    assert zero["degraded"] is False


@pytest.mark.timeout(150)
def test_realtime_never_stops_the_clock_for_a_frozen_agent(bike) -> None:
    """--realtime with a 5 s deadline and an agent frozen for 400 ms: the plant does not wait
    for it beyond the 10 ms control period (the step is taken with what arrived, the frozen
    agent's bits decided by the fallback and counted); without --realtime the same freeze
    holds a step for the whole freeze."""
    from agents.launcher import parse_fault, run

    freeze = [parse_fault("freeze:agent_3@100+400")]
    rt = run("h", "bicycle", bike, 4, steps=300, swarm="rtc", deadline_ms=5000, realtime=True,
             faults=freeze, restart=True)  # under load a missed period may drop the bicycle
    assert rt["realtime"] is True and rt["steps"] == 300
    assert rt["latency_us"]["max"] < 200_000  # capped by the period, not the 5 s deadline
    assert rt["deadline_steps"] >= 20 and rt["missing_by_agent"].get("agent_3", 0) >= 20
    assert rt["held_bits"] >= 4 * 20  # agent_3's 4 dims while frozen
    slow = run("h", "bicycle", bike, 4, steps=300, swarm="nrtc", deadline_ms=5000,
               faults=freeze, restart=True)
    assert slow["latency_us"]["max"] >= 300_000 and slow["missing_bits"] == 0


@pytest.mark.timeout(60)
def test_a_rogue_policy_server_cannot_keep_an_agent_from_the_real_policy(bike) -> None:
    """Two queryables answer the policy key: a rogue serving a damaged artifact under the real id
    (and one declaring a 238 GiB policy), and the real one. The fetch refuses the bad replies,
    stops listening to their replier and gets the real policy."""
    from agents.process import fetch_policy

    sw = "rogueq"
    eps = [f"tcp/127.0.0.1:{session.free_port()}" for _ in range(2)]
    zs = [session.open_session(session.make_config("plant", None, [ep])) for ep in eps]
    zs.append(session.open_session(session.make_config("agent", None, None, eps)))
    real, rogue, me = zs
    blob = bike.to_bytes()
    good = wire.chunks(sw, bike.policy_id, blob)
    damaged = wire.chunks(sw, bike.policy_id, blob[:-40] + bytes(40))
    asked = {"rogue": 0}

    def serve(chunks, name):
        def on_query(q):
            i = int(q.parameters.get("chunk") or 0)
            if name == "rogue":
                asked["rogue"] += 1
                c = chunks[i]  # first a chunk declaring a 238 GiB policy, then a damaged one
                q.reply(wire.policy_key(sw), wire.PolicyChunk(
                    c.swarm, c.policy_id, c.index, c.count, 238 << 30, c.data).encode())
            else:
                time.sleep(0.2)  # the real plant answers last: the rogue's replies come first
            q.reply(wire.policy_key(sw), chunks[i].encode())
        return on_query

    qs = [real.declare_queryable(wire.policy_key(sw), serve(good, "real")),
          rogue.declare_queryable(wire.policy_key(sw), serve(damaged, "rogue"))]
    try:
        time.sleep(0.5)
        pol, pid = fetch_policy(me, sw, bike.policy_id, timeout=20)
        assert pid == bike.policy_id and pol.policy_id == bike.policy_id
        assert asked["rogue"] >= 1  # the rogue was heard, and did not win
    finally:
        for q in qs:
            q.undeclare()
        for z in zs:
            z.close()
