"""The virtual cluster (agents/cluster.py): real network namespaces, veth links, the mutual-TLS
router of deploy/zenoh/mtls-router.json5 and per-process certificates.

Over the cluster: an agent cannot publish on another agent's bits key, cannot declare another
agent's liveliness token, cannot answer the policy query, and a peer without a certificate of
the swarm's CA cannot join -- each refusal beside its positive control (the same process doing
the allowed thing, which must get through), so no check passes vacuously.  Then a short swarm
across the cluster over TLS.  Skipped, with the reason, where namespaces cannot be made (not
root, no `ip netns`).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from swarm_helpers import ROOT, bicycle_policy_file

from agents import certs, cluster, secure

WHY = cluster.why_not()
needs_cluster = pytest.mark.skipif(WHY is not None, reason=f"virtual cluster: {WHY}")

PROBE = textwrap.dedent('''
    import json, os, sys, time, zenoh
    role, workdir, sync = sys.argv[1], sys.argv[2], sys.argv[3]
    os.chdir(workdir)
    cfg = json.loads(sys.argv[4])
    def wait_for(name, timeout=20.0):
        end = time.monotonic() + timeout
        while not os.path.exists(os.path.join(sync, name)):
            if time.monotonic() > end:
                raise SystemExit(f"{role}: timed out waiting for {name}")
            time.sleep(0.02)
    def mark(name):
        open(os.path.join(sync, name), "w").close()
    def drain(h):
        out = []
        while (x := h.try_recv()) is not None:
            out.append([str(x.key_expr), str(x.kind).split(".")[-1]])
        return out
    if role == "join":  # can this certificate open a session at all?
        try:
            z = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
        except Exception as exc:
            print(json.dumps({"joined": False, "error": " ".join(str(exc).split())[:200]}))
        else:
            z.close()
            print(json.dumps({"joined": True}))
        raise SystemExit(0)
    z = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    out = {}
    if role == "plant":
        sub = z.declare_subscriber("hswarm/demo/**")
        live = z.liveliness().declare_subscriber("hswarm/demo/alive/*")
        time.sleep(0.5); mark("plant-listening")
        wait_for("agent-done")
        time.sleep(1.0)
        out["heard"] = [k for k, _ in drain(sub)]
        out["tokens"] = drain(live)
        q = z.declare_queryable("hswarm/demo/policy")
        time.sleep(0.5); mark("plant-serving")
        end = time.monotonic() + 15
        while not os.path.exists(os.path.join(sync, "agent-queried")) and time.monotonic() < end:
            r = q.try_recv()
            if r is not None:
                r.reply("hswarm/demo/policy", b"plant")
            time.sleep(0.01)
    elif role == "rogue-server":  # agent_1 declares the policy queryable
        q = z.declare_queryable("hswarm/demo/policy")
        served = 0
        mark("rogue-serving")
        end = time.monotonic() + 25
        while not os.path.exists(os.path.join(sync, "agent-queried")) and time.monotonic() < end:
            r = q.try_recv()
            if r is not None:
                r.reply("hswarm/demo/policy", b"rogue"); served += 1
            time.sleep(0.01)
        out["served"] = served
    elif role == "agent":  # agent_0: its own keys (controls) and agent_1's (refusals)
        wait_for("plant-listening"); wait_for("rogue-serving")
        time.sleep(0.5)
        own_tok = z.liveliness().declare_token("hswarm/demo/alive/agent_0")
        other_tok = z.liveliness().declare_token("hswarm/demo/alive/agent_1")
        for _ in range(5):
            z.put("hswarm/demo/bits/agent_0", b"own")
            z.put("hswarm/demo/bits/agent_1", b"forged")
            z.put("hswarm/demo/state", b"forged-state")
            time.sleep(0.05)
        time.sleep(0.5); mark("agent-done")
        replies = lambda: [bytes(r.ok.payload.to_bytes()).decode() for r in
                           z.get("hswarm/demo/policy", timeout=2.0) if r.ok is not None]
        out["replies_before_plant"] = replies()
        wait_for("plant-serving")
        time.sleep(0.5)
        out["replies_with_plant"] = replies()
        mark("agent-queried")
        time.sleep(0.3)
        del own_tok, other_tok
    print(json.dumps(out), flush=True)
    z.close()
''')


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """A 1-router cluster with two agent hosts, the mTLS router running, certificates made."""
    work = tmp_path_factory.mktemp("cluster")
    c = cluster.Cluster(agent_hosts=2)
    c.up()
    try:
        dirs = cluster.tls_dirs(work, ["plant", "agent_0", "agent_1"], 1)
        ready = work / "router0.ready"
        c.start("router0", c.routers[0],
                [sys.executable, "-m", "hswarm.cli", "router", "--zenoh-config",
                 str(cluster.ROUTER_CONFIG), "--ready-file", str(ready)],
                dirs["router0"], work / "router0.log")
        cluster._wait_file(ready, 30, c.procs["router0"], work / "router0.log")
        yield c, work, dirs
    finally:
        left = c.down()
        assert left == [], f"namespaces left behind: {left}"
        assert not [n for n in cluster.list_namespaces() if n.startswith(c.name + "-")]


def client_cfg(tls_dir: str, timeout_ms: int = 3000, **tls) -> dict:
    d = secure.mtls_client_dict("tls/ca.crt", "tls/client.crt", "tls/client.key",
                                cluster.router_endpoints(1))
    d["connect"].update(timeout_ms=timeout_ms, exit_on_failure=True)
    d["transport"]["link"]["tls"].update(tls)
    return d


def probe(c: cluster.Cluster, ns: str, role: str, cwd: Path, sync: Path, cfg: dict
          ) -> subprocess.Popen:
    script = sync / "probe.py"
    if not script.exists():
        script.write_text(PROBE)
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, str(script), role,
                             str(cwd), str(sync), json.dumps(cfg)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def result(p: subprocess.Popen, timeout: float = 60.0) -> dict:
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


@needs_cluster
@pytest.mark.timeout(120)
def test_acl_refuses_other_agents_keys_and_the_policy(tls_cluster) -> None:
    c, work, dirs = tls_cluster
    sync = work / "sync"
    sync.mkdir()
    procs = {
        "plant": probe(c, c.plant, "plant", dirs["plant"], sync, client_cfg("plant")),
        "rogue": probe(c, c.hosts[1], "rogue-server", dirs["agent_1"], sync,
                       client_cfg("agent_1")),
        "agent": probe(c, c.hosts[0], "agent", dirs["agent_0"], sync, client_cfg("agent_0")),
    }
    res = {k: result(p) for k, p in procs.items()}
    heard, tokens = res["plant"]["heard"], res["plant"]["tokens"]
    # bits: its own key reaches the plant (control), agent_1's does not
    assert "hswarm/demo/bits/agent_0" in heard
    assert "hswarm/demo/bits/agent_1" not in heard
    assert "hswarm/demo/state" not in heard  # nor the state key
    # liveliness: its own token is seen (control), agent_1's is not
    assert ["hswarm/demo/alive/agent_0", "PUT"] in tokens
    assert not [t for t in tokens if t[0] == "hswarm/demo/alive/agent_1"]
    # the policy: agent_1's queryable never answers; the plant's does (control)
    assert res["agent"]["replies_before_plant"] == []
    assert res["agent"]["replies_with_plant"] == ["plant"]
    assert res["rogue"]["served"] == 0


@needs_cluster
@pytest.mark.timeout(120)
def test_peer_without_a_valid_certificate_cannot_join(tls_cluster, tmp_path) -> None:
    c, work, dirs = tls_cluster
    # another CA's certificate with an agent's name, and a client with no certificate at all
    other = tmp_path / "other"
    certs.make_all(other, ["agent_0"], {})
    rogue_dir = tmp_path / "rogue"
    (rogue_dir / "tls").mkdir(parents=True)
    (rogue_dir / "tls" / "ca.crt").write_bytes((dirs["agent_0"] / "tls" / "ca.crt").read_bytes())
    for ext in ("crt", "key"):
        (rogue_dir / "tls" / f"client.{ext}").write_bytes((other / f"agent_0.{ext}").read_bytes())
    nocert = client_cfg("x", timeout_ms=1000)  # a refused open waits out its timeout
    for k in ("connect_private_key", "connect_certificate"):
        del nocert["transport"]["link"]["tls"][k]
    sync = tmp_path / "sync"
    sync.mkdir()
    ns = c.hosts[1]
    good = result(probe(c, ns, "join", dirs["agent_0"], sync, client_cfg("agent_0")))
    forged = result(probe(c, ns, "join", rogue_dir, sync, client_cfg("agent_0", timeout_ms=1000)))
    bare = result(probe(c, ns, "join", dirs["agent_0"], sync, nocert))
    assert good == {"joined": True}  # the control: a certificate of the swarm's CA joins
    assert forged["joined"] is False, forged
    assert bare["joined"] is False, bare
    log = (work / "router0.log").read_text(errors="replace")
    assert "Traceback" not in log


@needs_cluster
@pytest.mark.timeout(180)
def test_swarm_across_the_cluster_over_mtls(tmp_path_factory, tmp_path) -> None:
    policy = bicycle_policy_file(tmp_path_factory)
    t0 = time.monotonic()
    with cluster.Cluster(agent_hosts=2) as c:
        # a 1 s deadline: a moment of load on a shared machine must not hold bits (agreement)
        s = cluster.run(c, str(policy), agents=4, steps=400, workdir=tmp_path, deadline_ms=1000)
        name = c.name
    assert not [n for n in cluster.list_namespaces() if n.startswith(name + "-")]
    assert s["steps"] == 400 and s["terminated"] is False and s["plant_exit_code"] == 0
    assert s["agreement"] == 1.0
    assert s["agent_to_agent_messages"] == 0 and s["agent_to_agent_unknown"] == []
    assert s["missing_bits"] == 0
    assert sorted(s["agent_reports"]) == [f"agent_{i}" for i in range(4)]
    assert set(s["cluster"]["placement"].values()) == set(c.hosts)  # really on two hosts
    assert s["authentication"].startswith("mutual TLS")
    assert time.monotonic() - t0 < 150


@needs_cluster
@pytest.mark.timeout(180)
def test_cluster_run_honours_the_options_it_accepts(tmp_path_factory, tmp_path) -> None:
    """``hswarm cluster run`` takes the plant's and agents' options from the same dataclasses
    as ``hswarm run``: --gather, --fallback, --replicas and --explore reach the processes."""
    from agents.options import ClusterOptions

    policy = bicycle_policy_file(tmp_path_factory)
    opts = ClusterOptions(action="run", agents=4, steps=300, deadline_ms=1000, gather="first",
                          fallback="zero", replicas=2, explore=0.2, seed=5, agent_hosts=2)
    with cluster.Cluster(agent_hosts=2) as c:
        s = cluster.run(c, str(policy), opts, workdir=tmp_path)
    assert s["gather"] == "first" and s["fallback"] == "zero" and s["replicas"] == 2
    assert s["not_waited_for"] > 0  # the hedged gather stepped without the slower copies
    explored = [r.get("explored", 0) for r in s["agent_reports"].values()]
    assert len(explored) == 4 and all(0 < e < 300 for e in explored), explored
    with pytest.raises(TypeError, match="not also"):
        cluster.run(None, str(policy), opts, agents=3)  # type: ignore[arg-type]


def test_certificates_carry_the_identity(tmp_path) -> None:
    paths = certs.make_all(tmp_path, ["plant", "agent_3"], {"router0": ["10.213.0.1"]})
    assert certs.common_name(paths["agent_3"][1]) == "agent_3"
    assert (paths["agent_3"][0].stat().st_mode & 0o777) == 0o600
    d = secure.mtls_router_dict("demo", ["agent_3"], "ca", "crt", "key")
    subj = {s["id"]: s for s in d["access_control"]["subjects"]}
    assert subj["agent_3"]["cert_common_names"] == ["agent_3"]
    assert "auth" not in d["transport"]
    assert d["transport"]["link"]["tls"]["enable_mtls"] is True


def test_deploy_mtls_files_are_generated_from_the_code(tmp_path) -> None:
    secure.write_mtls_configs(tmp_path, "demo", secure.agent_names(16))
    for name in ("mtls-router.json5", "mtls-client.json5"):
        assert (tmp_path / name).read_text() == (ROOT / "deploy" / "zenoh" / name).read_text()


@needs_cluster
def test_demo_script_tears_down_on_failure(tmp_path) -> None:
    """A run that fails (a policy file that does not exist) still leaves no namespace."""
    name = "hswt" + str(int(time.time() * 1000) % 10**6)
    r = subprocess.run([sys.executable, "-m", "hswarm.cli", "cluster", "run", "--name", name,
                        "--policy", str(tmp_path / "missing.npz"), "--agents", "2"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert "torn down" in r.stdout, r.stdout + r.stderr
    assert not [n for n in cluster.list_namespaces() if n.startswith(name + "-")]
