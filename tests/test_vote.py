"""A vote that cannot be bought (issue 23): bits that contradict their margins are refused on
the wire, each copy's margin is bounded (training scale; the copies' median for copies of one
function), and ``flip:P`` draws the flipped margin from the policy's training profile.

(a) and (b) run a real plant with 3 copies on loopback: agent_0..agent_2 are real ``hswarm
agent`` processes, agent_3 is a raw Zenoh session of this test on the run's bus."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from agents import session, wire
from agents.plant import Plant, close_plant
from hswarm.lab.paper import train_policy
from hswarm.policy import MARGIN_LEVELS, _rule, margin_quantiles

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def bike(tmp_path_factory):
    pol = train_policy("bicycle", "h-alp", episodes=50, seed=0)
    return pol, pol.save(tmp_path_factory.mktemp("vote") / "bicycle.npz")


def test_the_profile_is_stored_and_old_artifacts_still_load(bike) -> None:
    pol, _ = bike
    q = margin_quantiles(pol)
    assert q.shape == (1, 16, len(MARGIN_LEVELS)) and np.all(q[..., -1] > 0)
    assert np.array_equal(margin_quantiles(pol.slice([3, 1])), q)  # global rows in a slice
    old = pol.slice(range(16))
    old.summary = {k: v for k, v in pol.summary.items() if k != "margin_profile"}
    from hswarm.artifact import policy_from_bytes

    back = policy_from_bytes(old.to_bytes())
    assert margin_quantiles(back) is None  # an artifact without it: loadable, no profile


def test_the_wire_refuses_bits_that_contradict_their_margins(bike) -> None:
    pol, _ = bike
    pid = pol.policy_id

    def msg(bits, margins):
        return wire.Bits("s", 1, "agent_0", (0, 1, 2), bits, tuple(margins), pid, 5).encode()

    assert wire.decode_bits(msg(0b001, [0.5, 0.0, -0.0])).bits == 0b001  # ties -> 0
    for bits, m in ((0b011, [0.5, 0.0, -1.0]), (0b000, [1e-300, -1.0, -1.0]),
                    (0b100, [-1e6, -1e6, -1e6])):
        with pytest.raises(wire.InconsistentBits):
            wire.decode_bits(msg(bits, m))
    assert wire.InconsistentBits.cause == "inconsistent_bits"
    # the agents' fast path (decide_packed + BitsPacker) always writes consistent messages,
    # by the one rule of hswarm.policy (checked against _rule, ties included)
    rng = np.random.default_rng(0)
    sl = pol.slice([0, 13, 5])
    pack = wire.BitsPacker("s", "agent_0", sl.dims, pid).pack
    for s in rng.normal(0, 0.3, (300, 4)):
        bits, m = sl.decide_packed(s)
        b = wire.decode_bits(pack(1, bits, m, 7))
        assert b.bits == sum(int(x) << k for k, x in enumerate(_rule(np.array(m), 0.0)))


def _attacker(ep: str, swarm: str, dims, pid: str, mode: str, stop: threading.Event,
              sent: list) -> None:
    """agent_3 on the run's bus: answers every state with margins of -1e6 on every dimension,
    with consistent bits (``huge``) or with bits that say 1 (``contradict``)."""
    z = session.open_session(session.make_config("agent", connect=[ep]))
    try:
        sub = z.declare_subscriber(wire.state_key(swarm), zenoh.handlers.FifoChannel(1024))
        pub = z.declare_publisher(wire.bits_key(swarm, "agent_3"))
        pack = wire.BitsPacker(swarm, "agent_3", dims, pid).pack
        token = z.liveliness().declare_token(wire.alive_key(swarm, "agent_3"))
        n = len(dims)
        bits = 0 if mode == "huge" else (1 << n) - 1
        while not stop.is_set():
            s = sub.try_recv()
            if s is None:
                time.sleep(0.0003)
                continue
            st = wire.decode_state(s.payload.to_bytes())
            pub.put(pack(st.step, bits, [-1e6] * n, time.time_ns()))
            sent.append(st.step)
        token.undeclare()
    finally:
        z.close()


def _attacked_run(bike, mode: str, steps: int, swarm: str, **plant_kw) -> tuple[dict, int]:
    pol, path = bike
    ep = f"tcp/127.0.0.1:{session.free_port()}"
    z = session.open_session(session.make_config("plant", listen=[ep]))
    plant = Plant(z, swarm, "bicycle", pol, 4, replicas=3, **plant_kw)
    stop, sent, procs = threading.Event(), [], []
    th = threading.Thread(target=_attacker, args=(ep, swarm, plant.groups["agent_3"],
                                                  pol.policy_id, mode, stop, sent), daemon=True)
    try:
        env = dict(os.environ, PYTHONPATH=REPO)
        for a in ("agent_0", "agent_1", "agent_2"):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "hswarm.cli", "agent", "--swarm", swarm, "--agent", a,
                 "--dims", ",".join(map(str, plant.groups[a])), "--connect", ep,
                 "--policy", str(path), "--exit-with-parent"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        th.start()
        plant.wait_for_agents(timeout=60)
        s = plant.run(steps)
    finally:
        stop.set()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        th.join(10)
        close_plant(plant, z)
    return s, len(sent)


@pytest.mark.timeout(120)
def test_a_copy_at_minus_a_million_buys_no_decision(bike) -> None:
    """(a) agent_3 holds one of the 3 copies of 12 of the 16 dimensions and sends -1e6 on all
    of them (bits consistent): every decision is still the honest copies' (the centralised
    policy's), and its margins are counted as clipped."""
    steps = 300
    s, sent = _attacked_run(bike, "huge", steps, "vote-a", deadline_ms=2000)
    assert s["steps"] == steps and not s["terminated"]
    assert s["missing_bits"] == 0 and s["invalid_messages"] == 0
    assert s["agreement"] == 1.0
    assert s["clipped_margins"] >= 12 * steps  # every attacker margin, at least
    assert s["margin_bounds"]["median_bound"] and "training" in s["margin_bounds"]["source"]


@pytest.mark.timeout(120)
def test_bits_that_contradict_their_margins_are_refused_and_counted(bike) -> None:
    """(b) agent_3's bits say 1 where its margins say -1e6: refused as ``inconsistent_bits``,
    never voted; the honest copies decide (``--gather first`` does not wait for it)."""
    steps = 300
    s, sent = _attacked_run(bike, "contradict", steps, "vote-b", deadline_ms=2000,
                            gather="first")
    assert s["steps"] == steps and not s["terminated"]
    assert sent >= steps - 5
    assert s["dropped"]["inconsistent_bits"] >= sent - 5
    assert s["invalid_messages"] == s["dropped"]["inconsistent_bits"]
    assert s["agreement"] == 1.0 and s["held_bits"] == 0


def test_flip_draws_the_flipped_margin_from_the_training_profile(bike) -> None:
    """(c) ``flip:P`` flips the bit and gives the copy a margin drawn from the policy's
    training profile, with the flipped bit's sign: within the scale whatever the real margin
    was, and distributed as the profile (half of the draws at or below its median)."""
    pol, _ = bike
    z = session.open_session(session.make_config(
        "plant", listen=[f"tcp/127.0.0.1:{session.free_port()}"]))
    plant = Plant(z, "flip", "bicycle", pol, 4, replicas=3)
    try:
        plant.flip_p = 1.0
        q = margin_quantiles(pol)[0]
        a = "agent_1"
        dims = plant.groups[a]
        n, draws = len(dims), []
        for i in range(400):
            m = [1e3 if (i >> k) & 1 else -1e3 for k in range(n)]  # far outside the scale
            bits = sum(1 << k for k in range(n) if m[k] > 0)
            b = wire.Bits("flip", i, a, dims, bits, tuple(m), pol.policy_id, 0)
            plant._flip(b)
            assert b.bits == bits ^ ((1 << n) - 1)  # every bit flipped (P = 1)
            assert [x > 0 for x in b.margins] == [bool((b.bits >> k) & 1) for k in range(n)]
            draws.append(np.abs(b.margins))
        D = np.asarray(draws)  # (400, n)
        scale, median = q[list(dims), -1], q[list(dims), 10]
        assert np.all(D > 0) and np.all(D <= scale)
        below = (D <= median).mean(axis=0)
        assert np.all(np.abs(below - 0.5) < 0.1), below
        assert plant.flipped_bits == 400 * n
    finally:
        close_plant(plant, z)


def test_an_ensemble_copy_weighs_at_most_a_full_confidence_member(tmp_path_factory) -> None:
    """Members differ on purpose, so an ensemble gets the training-scale bound only: a copy at
    -1e6 counts as its member's scale -- two members at their full scale outvote it wherever
    their scales sum to more."""
    ens = train_policy("bicycle", "h-alp-ens3", episodes=50, seed=1)
    q = margin_quantiles(ens)
    assert q.shape == (3, 16, len(MARGIN_LEVELS))
    z = session.open_session(session.make_config(
        "plant", listen=[f"tcp/127.0.0.1:{session.free_port()}"]))
    plant = Plant(z, "ens", "bicycle", ens, 4, replicas=3)
    try:
        got = {}
        for a, dims in plant.groups.items():
            members = plant.copies[a]
            m = [-1e6 if a == "agent_3" else float(q[r, j, -1])
                 for j, r in zip(dims, members, strict=True)]
            got[a] = wire.Bits("ens", 0, a, dims, sum(1 << k for k, x in enumerate(m) if x > 0),
                               tuple(m), ens.policy_id, 0)
        out = plant._decode(got, np.zeros(4))
        want = np.zeros(16)
        member_of = {}
        for a, dims in plant.groups.items():
            for j, r in zip(dims, plant.copies[a], strict=True):
                member_of.setdefault(j, {})[r] = a
        for j in range(16):
            total = sum(-q[r, j, -1] if a == "agent_3" else q[r, j, -1]
                        for r, a in member_of[j].items())
            want[j] = total > 0
        assert want.sum() >= 12  # the attacker's 12 dimensions mostly stay honest
        assert np.array_equal(out, want)
        assert plant.clipped_margins == 12
        assert not plant.summary()["margin_bounds"]["median_bound"]
    finally:
        close_plant(plant, z)
