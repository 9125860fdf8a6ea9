"""The secure router configuration: user/password authentication plus access control.

Every process authenticates with a user name (``plant``, ``agent_0`` ... ``agent_{n-1}``,
``admin`` for ``hswarm swap``) and the router (default permission ``deny``) lets each do exactly
what the key table (:data:`agents.keys.KEYS`) gives its role, and forwards (egress) to each
what its role must hear -- the rules are generated from the table (:func:`acl_rules`):

* each agent puts only on its own bits key ``hswarm/<swarm>/bits/<agent>``, declares a
  liveliness token only on ``hswarm/<swarm>/alive/<agent>``, subscribes only to the state and
  the swap announcements and queries only ``hswarm/<swarm>/policy``;
* the plant puts only the state and the swap announcements, serves the policy and
  ``hswarm/<swarm>/admin/swap`` and subscribes to the swarm's bits, liveliness and audit;
* ``admin`` may only query ``hswarm/<swarm>/admin/swap`` (a live swap).

Everything else is dropped by the router: a client that puts on another agent's bits key
reaches nobody, an agent cannot ask for a swap.

``deploy/zenoh/secure-router.json5`` is :func:`secure_router_dict` for swarm ``demo`` with 16
agents; ``hswarm router --write-secure-config PATH --swarm NAME --agents N`` writes another.
"""

from __future__ import annotations

import json
from pathlib import Path

from agents import keys, wire


def agent_names(n: int) -> list[str]:
    """The default agent names of a swarm of ``n`` agents (the swarm env's names)."""
    return [f"agent_{i}" for i in range(n)]


def acl_rules(swarm: str, agents: list[str],
              roles: tuple[str, ...] = (keys.PLANT, keys.AGENT, keys.ADMIN)
              ) -> tuple[list[dict], list[dict], list[dict]]:
    """``(rules, subjects, policies)`` of the access control, generated from the key table
    (:func:`agents.keys.acl_grants`): per role and flow one rule for each set of messages
    allowed on the same key expressions.  Rules that hold for every agent are shared
    (``agents-...``); an agent's own keys are its own rules (``agent_3-...``)."""
    grants = keys.acl_grants(swarm, agents, roles)
    # (subject, flow) -> key expression -> messages; an agent's grants split into shared ones
    # (the same for every agent) and its own
    per: dict[tuple[str, str], dict[str, set[str]]] = {}
    for g in grants:
        shared = g.role == keys.AGENT and all(
            keys.Grant(g.role, a, g.flow, g.message, g.key_expr) in grants for a in agents)
        subj = "agents" if shared else g.who
        per.setdefault((subj, g.flow), {}).setdefault(g.key_expr, set()).add(g.message)
    rules: list[dict] = []
    names: dict[str, list[str]] = {}
    for (subj, flow), exprs in per.items():
        by_msgs: dict[tuple[str, ...], list[str]] = {}
        for e, msgs in exprs.items():
            by_msgs.setdefault(tuple(m for m in keys.ACL_MESSAGES if m in msgs), []).append(e)
        for i, (msgs, es) in enumerate(sorted(by_msgs.items())):
            rid = f"{subj}-{flow}-{i}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow],
                          "messages": list(msgs), "key_exprs": sorted(es)})
            names.setdefault(subj, []).append(rid)
    subjects: list[dict] = []
    policies: list[dict] = []
    users = ([keys.PLANT] if keys.PLANT in roles else []) + (
        list(agents) if keys.AGENT in roles else []) + (
        [keys.ADMIN_USER] if keys.ADMIN in roles else [])
    for u in users:
        subjects.append({"id": u, "usernames": [u]})
        own = names.get(u, [])
        policies.append({"id": u, "rules": own + (names.get("agents", []) if u in agents
                                                   else []), "subjects": [u]})
    return rules, subjects, policies


def secure_router_dict(
    swarm: str,
    agents: list[str],
    listen: str = "tcp/0.0.0.0:7447",
    dictionary_file: str = "credentials.txt",
) -> dict:
    """The router configuration for ``swarm`` with the given agent names (see module doc);
    its access control is generated from the key table (:func:`acl_rules`)."""
    wire.check_name(swarm, "swarm")
    for a in agents:
        wire.check_name(a, "agent")
        if a in (keys.PLANT, keys.ADMIN_USER):
            raise ValueError(f"agent name {a!r} is taken by the {a} role")
    rules, subjects, policies = acl_rules(swarm, agents)
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tx": {"lease": 1000}},
            "unicast": {"lowlatency": True, "qos": {"enabled": False}},
            "auth": {"usrpwd": {"dictionary_file": dictionary_file}},
        },
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        },
    }


HEADER = """\
// hswarm secure router: user/password authentication + access control (default deny).
// Generated by `hswarm router --write-secure-config` for swarm "{swarm}" with {n} agents.
// The rules are generated from the key table (agents/keys.py): each agent may put only on
// hswarm/{swarm}/bits/<its user name>, the plant only on hswarm/{swarm}/state and .../swap;
// only user "admin" (hswarm swap) may query hswarm/{swarm}/admin/swap.
// Passwords live in {dictionary_file} (one `user:password` per line,
// path relative to the router's working directory): CHANGE THEM before any real deployment.
// Run: hswarm router --zenoh-config secure-router.json5   (from deploy/zenoh/)
"""


def write_secure_config(
    path: str | Path,
    swarm: str,
    agents: list[str],
    listen: str = "tcp/0.0.0.0:7447",
    dictionary_file: str = "credentials.txt",
) -> Path:
    """Write :func:`secure_router_dict` as a commented JSON5 file."""
    d = secure_router_dict(swarm, agents, listen, dictionary_file)
    text = HEADER.format(swarm=swarm, n=len(agents), dictionary_file=dictionary_file)
    path = Path(path)
    path.write_text(text + json.dumps(d, indent=2) + "\n")
    return path


def write_credentials(path: str | Path, agents: list[str], secret: str = "change-me") -> Path:
    """A demo credentials dictionary: ``user:password`` for the plant, every agent and the
    admin identity of ``hswarm swap`` (:data:`agents.keys.ADMIN_USER`)."""
    lines = [f"{u}:{u}-{secret}" for u in ["plant", *agents, keys.ADMIN_USER]]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


# ====================================================================== mutual TLS identities
def tls_link(ca: str, cert: str, key: str, listener: bool = False) -> dict:
    """``transport/link/tls`` of a process that proves its identity with ``cert``/``key`` (from
    ``hswarm certs``) and trusts only ``ca``; a ``listener`` (router) also requires a client
    certificate from every peer (``enable_mtls``)."""
    d = {"root_ca_certificate": ca, "enable_mtls": True,
         "connect_private_key": key, "connect_certificate": cert}
    if listener:
        d.update({"listen_private_key": key, "listen_certificate": cert})
    return d


def mtls_router_dict(
    swarm: str,
    agents: list[str],
    ca: str,
    cert: str,
    key: str,
    listen: str = "tls/0.0.0.0:7447",
    plant: str = "plant",
    routers: tuple[str, ...] = ("router0", "router1"),
) -> dict:
    """:func:`secure_router_dict` with identities from client certificates instead of passwords:
    the same rules, each subject matched by its certificate's common name
    (``cert_common_names``: ``plant``, ``agent_i``), a ``tls/`` listener that requires a client
    certificate signed by ``ca``, and no user/password dictionary.  ``routers``: the common
    names of routers linked to this one (a second router for fail-over), allowed every message
    of the swarm both ways -- each router enforces the rules for its own clients."""
    d = secure_router_dict(swarm, agents, listen)
    del d["transport"]["auth"]
    d["transport"]["link"]["tls"] = tls_link(ca, cert, key, listener=True)
    acl = d["access_control"]
    for s in acl["subjects"]:
        name = s.pop("usernames")[0]
        s["cert_common_names"] = [plant if name == "plant" else name]
    if routers:
        grants = keys.acl_grants(swarm, agents, (keys.ROUTER,))
        for flow in (keys.INGRESS, keys.EGRESS):  # one rule, both ways, as the table says
            assert {g.message for g in grants if g.flow == flow} == set(keys.ACL_MESSAGES)
        acl["rules"].append({
            "id": "routers-all", "permission": "allow", "flows": [keys.INGRESS, keys.EGRESS],
            "messages": list(keys.ACL_MESSAGES),
            "key_exprs": sorted({g.key_expr for g in grants}),
        })
        acl["subjects"].append({"id": "routers", "cert_common_names": list(routers)})
        acl["policies"].append({"id": "routers", "rules": ["routers-all"],
                                "subjects": ["routers"]})
    return d


MTLS_ROUTER_HEADER = """\
// hswarm router with mutual TLS: every client proves its identity with a certificate signed by
// the swarm's CA (`hswarm certs`), and the access control (default deny) matches the
// certificate's common name: agent_3's certificate may put only on hswarm/{swarm}/bits/agent_3
// and declare only the token hswarm/{swarm}/alive/agent_3, only the plant's may put the state
// and the swap announcements and serve the policy, only "admin"'s may ask for a live swap
// (hswarm certs --client admin); router0/router1 (a second router linked to this one) pass
// everything. The rules are generated from the key table (agents/keys.py).
// Generated by agents.secure.mtls_router_dict for swarm "{swarm}" with {n} agents. Paths are
// relative to the working directory, whose tls/ holds ca.crt, router.crt and router.key:
//   cd /etc/hswarm/zenoh && hswarm router --zenoh-config mtls-router.json5
// A second router: the same file, its own certificate, `--connect tls/ROUTER0:7447`.
"""

MTLS_CLIENT_HEADER = """\
// hswarm plant or agent on a mutual-TLS router (mtls-router.json5): its identity is the common
// name of tls/client.crt (plant, agent_0, ...), signed by the CA in tls/ca.crt; paths are
// relative to the working directory. Set the router(s) with --connect tls/ROUTER:7447 (twice
// for two routers: a client holds one router session and fails over to the other).
"""


def write_mtls_configs(directory: str | Path, swarm: str, agents: list[str]) -> list[Path]:
    """``mtls-router.json5`` and ``mtls-client.json5`` (paths ``tls/...`` relative to the
    working directory) into ``directory``."""
    directory = Path(directory)
    r = mtls_router_dict(swarm, agents, "tls/ca.crt", "tls/router.crt", "tls/router.key")
    c = mtls_client_dict("tls/ca.crt", "tls/client.crt", "tls/client.key",
                         ["tls/router.example:7447"])
    out = []
    for name, head, body in (("mtls-router.json5", MTLS_ROUTER_HEADER, r),
                             ("mtls-client.json5", MTLS_CLIENT_HEADER, c)):
        p = directory / name
        p.write_text(head.format(swarm=swarm, n=len(agents)) + json.dumps(body, indent=2) + "\n")
        out.append(p)
    return out


def mtls_client_dict(ca: str, cert: str, key: str, connect: list[str]) -> dict:
    """The client configuration of a plant or agent on a mutual-TLS router: ``connect`` are
    ``tls/HOST:PORT`` endpoints, the identity is the certificate's common name."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect), "timeout_ms": -1, "exit_on_failure": False},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tx": {"lease": 1000}, "tls": tls_link(ca, cert, key)},
            "unicast": {"lowlatency": True, "qos": {"enabled": False}},
        },
    }
