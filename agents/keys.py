"""The one table of the swarm's key expressions: who puts, subscribes, queries or serves what.

Every key expression a process of the swarm declares, puts, subscribes, queries or serves is a
row of :data:`KEYS`: a name, a template (``hswarm/{swarm}/bits/{agent}``), which roles use it
and how, and one line saying what it carries.  Everything else is derived from it:

* the key functions of :mod:`agents.wire` (``state_key``, ``bits_key`` ...) and the strings the
  plant, the agents and ``hswarm swap`` declare (:func:`expr`, :func:`prefix`);
* the access control of the secure routers (:func:`acl_grants`, used by
  :func:`agents.secure.secure_router_dict` and :func:`agents.secure.mtls_router_dict`);
* the key list of ``docs/runtime.md`` (:func:`markdown_table`).

:func:`check_keys` names every violation of the table's own contract, and of a list of
observed uses (a role using a key the table does not give it), in the style of PettingZoo's
``parallel_api_test``; :func:`key_violations` returns them as a list.

Roles: ``plant``; ``agent`` (an H or echo agent: ``{agent}`` is its own name); ``central``
(the central decider, which speaks for every agent); ``chain`` (a link of ``--coordination
sequential``: it hears its own ``chain/{agent}`` and puts on its successor's); ``admin`` (the
``hswarm swap`` tool); ``router`` (a router linked to another, mTLS cluster: it passes every
message of the swarm, each router enforcing the rules for its own clients).

Pure Python, no Zenoh: this module sits in the lowest layer of ``agents``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

# ------------------------------------------------------------------------------- vocabulary
PLANT, AGENT, CENTRAL, CHAIN, ADMIN, ROUTER = "plant", "agent", "central", "chain", "admin", \
    "router"
ROLES = (PLANT, AGENT, CENTRAL, CHAIN, ADMIN, ROUTER)
#: The user name / certificate common name of the admin role (``hswarm swap``)
ADMIN_USER = "admin"

PUT, SUBSCRIBE, TOKEN, LIVESUB, QUERY, SERVE, ROUTE = (
    "put", "subscribe", "token", "liveliness-subscribe", "query", "serve", "route")
OPS = (PUT, SUBSCRIBE, TOKEN, LIVESUB, QUERY, SERVE, ROUTE)

#: Zenoh access-control message kinds (``access_control/rules/*/messages``)
ACL_MESSAGES = ("put", "delete", "query", "reply", "declare_subscriber", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
INGRESS, EGRESS = "ingress", "egress"


@dataclass(frozen=True)
class Key:
    """One row of the table: ``template`` with ``{swarm}`` (and maybe ``{agent}``), the
    operations of each role that uses it, and what it carries.  ``local``: session-local
    traffic of one process (never leaves it, so no router rule)."""

    name: str
    template: str
    uses: Mapping[str, frozenset[str]]
    description: str
    local: bool = False

    @property
    def per_agent(self) -> bool:
        return "{agent}" in self.template

    def expr(self, swarm: str, agent: str | None = None) -> str:
        """The concrete key expression; ``agent=None`` on a per-agent row gives ``*``."""
        return self.template.format(swarm=swarm, agent="*" if agent is None else agent)

    def roles(self, op: str) -> tuple[str, ...]:
        """The roles that do ``op`` on this key, in :data:`ROLES` order."""
        return tuple(r for r in ROLES if op in self.uses.get(r, ()))


def _uses(**kw: Iterable[str]) -> dict[str, frozenset[str]]:
    return {role: frozenset(ops) for role, ops in kw.items()}


KEYS: tuple[Key, ...] = (
    Key("state", "hswarm/{swarm}/state",
        _uses(plant=[PUT], agent=[SUBSCRIBE], central=[SUBSCRIBE], chain=[SUBSCRIBE]),
        "the global state of one step (`State`), plant to every decider"),
    Key("bits", "hswarm/{swarm}/bits/{agent}",
        _uses(agent=[PUT], central=[PUT], chain=[PUT]),
        "one agent's decisions for a step (`Bits`); the central decider puts every agent's"),
    Key("bits_all", "hswarm/{swarm}/bits/*",
        _uses(plant=[SUBSCRIBE]),
        "the plant's hot subscriber: every agent's bits (and its own deadline wake-up)"),
    Key("deadline", "hswarm/{swarm}/bits/_deadline",
        _uses(plant=[PUT]),
        "the plant's session-local wake-up at a step's deadline or an agent's death (nonce'd)",
        local=True),
    Key("alive", "hswarm/{swarm}/alive/{agent}",
        _uses(agent=[TOKEN], central=[TOKEN], chain=[TOKEN]),
        "an agent's liveliness token, declared once it can answer"),
    Key("alive_all", "hswarm/{swarm}/alive/*",
        _uses(plant=[LIVESUB]),
        "the plant's liveliness subscribers (with history): joins and deaths"),
    Key("policy", "hswarm/{swarm}/policy",
        _uses(plant=[SERVE], agent=[QUERY], central=[QUERY], chain=[QUERY]),
        "the policy artifact in `PolicyChunk` replies (`?chunk=i;policy_id=...`)"),
    Key("swap", "hswarm/{swarm}/swap",
        _uses(plant=[PUT], agent=[SUBSCRIBE], central=[SUBSCRIBE]),
        "a live swap announced ahead of its step (`Swap`); agents then query the policy by id"),
    Key("admin_swap", "hswarm/{swarm}/admin/swap",
        _uses(plant=[SERVE], admin=[QUERY]),
        "`hswarm swap`'s request (a policy artifact); the reply names the switching step"),
    Key("chain", "hswarm/{swarm}/chain/{agent}",
        _uses(chain=[PUT, SUBSCRIBE, SERVE, QUERY]),
        "`--coordination sequential`: the bits decided so far, link k-1 to link k (a link "
        "serves a marker queryable on its own key; its predecessor's querier waits for it)"),
    Key("swarm", "hswarm/{swarm}/**",
        _uses(plant=[SUBSCRIBE], router=[ROUTE]),
        "the plant's audit subscriber (classifies every other message); linked routers pass "
        "every message of the swarm"),
)

_BY_NAME = {k.name: k for k in KEYS}


def key(name: str) -> Key:
    """The row called ``name``; ``KeyError`` names the rows there are."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"no key {name!r} in the key table (rows: {', '.join(_BY_NAME)})") \
            from None


def expr(name: str, swarm: str, agent: str | None = None) -> str:
    """The key expression of row ``name`` for ``swarm`` (and ``agent``; ``None`` = ``*``)."""
    return key(name).expr(swarm, agent)


def prefix(name: str, swarm: str) -> str:
    """A per-agent row's key up to the agent's name (``hswarm/<swarm>/bits/``): the plant
    takes the agent's name from a received key by cutting this off."""
    k = key(name)
    if not k.template.endswith("{agent}"):
        raise ValueError(f"key {name!r} ({k.template}) does not end in the agent's name")
    return k.template[: -len("{agent}")].format(swarm=swarm)


def swarm_prefix(swarm: str) -> str:
    """``hswarm/<swarm>``: every key of the swarm is below it."""
    return expr("swarm", swarm)[: -len("/**")]


# ------------------------------------------------------------------------------- key exprs
def _chunks(k: str) -> list[str]:
    return k.split("/")


def intersects(a: str, b: str) -> bool:
    """Do key expressions ``a`` and ``b`` (chunks, ``*``, ``**``; no partial wildcards) match
    a common key?"""
    def go(x: list[str], y: list[str]) -> bool:
        if not x or not y:
            return all(c == "**" for c in x + y)
        if x[0] == "**":
            return go(x[1:], y) or go(x, y[1:])
        if y[0] == "**":
            return go(x, y[1:]) or go(x[1:], y)
        if x[0] == "*" or y[0] == "*" or x[0] == y[0]:
            return go(x[1:], y[1:])
        return False

    return go(_chunks(a), _chunks(b))


def includes(a: str, b: str) -> bool:
    """Does key expression ``a`` match every key ``b`` matches?"""
    def go(x: list[str], y: list[str]) -> bool:
        if not x:
            return not y
        if x[0] == "**":
            return go(x[1:], y) or (bool(y) and go(x, y[1:]))
        if not y or y[0] == "**":
            return False
        if x[0] == "*" or x[0] == y[0]:
            return go(x[1:], y[1:])
        return False

    return go(_chunks(a), _chunks(b))


# ------------------------------------------------------------------------------- the ACL
@dataclass(frozen=True, order=True)
class Grant:
    """One permission the router must give: ``role`` (for ``agent``: the agent ``who``) may
    send (``ingress``) or be sent (``egress``) message ``message`` on ``key_expr``."""

    role: str
    who: str
    flow: str
    message: str
    key_expr: str


def acl_grants(swarm: str, agents: Iterable[str],
               roles: Iterable[str] = (PLANT, AGENT, ADMIN),
               table: tuple[Key, ...] = KEYS) -> list[Grant]:
    """Every permission the table implies for ``roles`` through a router, sorted.

    An operation needs the message itself (ingress) and what comes back or must be known
    (egress): a subscriber is sent the puts on its expression; a publisher must be sent the
    declarations of the other roles' matching subscribers (Zenoh sends only where a subscriber
    is known); a querier is sent the replies and the matching queryables' declarations; a
    queryable is sent the queries; a liveliness subscriber is sent the tokens."""
    agents = list(agents)
    roles = tuple(roles)
    out: set[Grant] = set()

    def whos(role: str) -> list[str]:
        return agents if role == AGENT else [role]

    def add(role: str, flow: str, msgs: Iterable[str], exprs: Iterable[str],
            who: str | None = None) -> None:
        for w in ([who] if who is not None else whos(role)):
            for m in msgs:
                for e in exprs:
                    out.add(Grant(role, w, flow, m, e.replace("{me}", w)))

    live = [k for k in table if not k.local]
    for k in live:
        own = k.template.format(swarm=swarm, agent="{me}")  # the agent's own name, per agent
        for role in roles:
            ops = k.uses.get(role, frozenset())
            mine = own if role == AGENT else k.expr(swarm)
            if PUT in ops:
                add(role, INGRESS, ["put"], [mine])
                for k2 in live:  # learn the other roles' matching subscribers
                    if intersects(k2.expr(swarm), k.expr(swarm)) and any(
                            SUBSCRIBE in k2.uses.get(r, ()) for r in ROLES if r != role):
                        add(role, EGRESS, ["declare_subscriber"], [k2.expr(swarm)])
            if SUBSCRIBE in ops:
                add(role, INGRESS, ["declare_subscriber"], [mine])
                add(role, EGRESS, ["put"], [mine])
            if TOKEN in ops:
                add(role, INGRESS, ["liveliness_token"], [mine])
            if LIVESUB in ops:
                add(role, INGRESS, ["declare_liveliness_subscriber", "liveliness_query"], [mine])
                add(role, EGRESS, ["liveliness_token"], [mine])
            if QUERY in ops:
                add(role, INGRESS, ["query"], [mine])
                add(role, EGRESS, ["reply"], [mine])
                for k2 in live:
                    if intersects(k2.expr(swarm), k.expr(swarm)) and any(
                            SERVE in k2.uses.get(r, ()) for r in ROLES if r != role):
                        add(role, EGRESS, ["declare_queryable"], [k2.expr(swarm)])
            if SERVE in ops:
                add(role, INGRESS, ["declare_queryable", "reply"], [mine])
                add(role, EGRESS, ["query"], [mine])
            if ROUTE in ops:
                for flow in (INGRESS, EGRESS):
                    add(role, flow, ACL_MESSAGES, [k.expr(swarm)])
    return sorted(out)


def allowed(grants: Iterable[Grant], who: str, flow: str, message: str, key_expr: str) -> bool:
    """Do ``grants`` let ``who`` send/receive ``message`` on ``key_expr`` (a rule's key
    expression must include the message's)?"""
    return any(g.who == who and g.flow == flow and g.message == message
               and includes(g.key_expr, key_expr) for g in grants)


# ------------------------------------------------------------------------------- checks
@dataclass(frozen=True)
class Use:
    """An observed use: ``role`` (as agent ``agent``, if per agent) did ``op`` on ``key``."""

    role: str
    op: str
    key: str
    agent: str | None = None


def covers(k: Key, swarm: str, use: Use) -> bool:
    """Does row ``k`` give ``use.role`` the operation ``use.op`` on ``use.key``?  On a
    per-agent row an ``agent`` (whose name is given) is held to its own key; the central
    decider speaks for every agent and a chain link also uses its successor's key."""
    if use.op not in k.uses.get(use.role, ()):
        return False
    if k.per_agent and use.role == AGENT and use.agent is not None:
        return use.key == k.expr(swarm, use.agent)
    return includes(k.expr(swarm), use.key)


def key_violations(table: tuple[Key, ...] = KEYS, uses: Iterable[Use] = (),
                   swarm: str = "demo") -> list[str]:
    """Every violation of the key table's contract, and every use in ``uses`` the table does
    not declare, one sentence each (empty: all good)."""
    bad: list[str] = []
    names: set[str] = set()
    for k in table:
        where = f"key {k.name!r} ({k.template})"
        if k.name in names:
            bad.append(f"{where}: the name appears twice in the table")
        names.add(k.name)
        if not k.template.startswith("hswarm/{swarm}/"):
            bad.append(f"{where}: a template must start with hswarm/{{swarm}}/")
        rest = k.template.replace("{swarm}", "s").replace("{agent}", "a")
        if "{" in rest or "}" in rest:
            bad.append(f"{where}: only {{swarm}} and {{agent}} may be filled in")
        for c in rest.split("/"):
            if c == "" or (("*" in c or "$" in c) and c not in ("*", "**")):
                bad.append(f"{where}: chunk {c!r} is not a plain chunk, * or **")
        if not k.description.strip():
            bad.append(f"{where}: no description")
        if not k.uses:
            bad.append(f"{where}: no role uses it")
        for role, ops in k.uses.items():
            if role not in ROLES:
                bad.append(f"{where}: unknown role {role!r} (roles: {', '.join(ROLES)})")
            for op in sorted(ops - set(OPS)):
                bad.append(f"{where}: {role} does unknown operation {op!r} "
                           f"(operations: {', '.join(OPS)})")
            if ROUTE in ops and role != ROUTER:
                bad.append(f"{where}: only the router routes, not {role}")
        if k.local and len(k.uses) != 1:
            bad.append(f"{where}: a session-local key belongs to exactly one role")
    # every message someone sends has a receiver in the table, and the other way round
    pairs = ((PUT, SUBSCRIBE, "is put", "nobody subscribes to it"),
             (SUBSCRIBE, PUT, "is subscribed to", "nobody puts on it"),
             (QUERY, SERVE, "is queried", "nobody serves it"),
             (SERVE, QUERY, "is served", "nobody queries it"),
             (TOKEN, LIVESUB, "carries liveliness tokens", "no liveliness subscriber hears them"))
    for k in table:
        for op, other, did, missing in pairs:
            if not k.roles(op):
                continue
            # session-local traffic must be heard by its own role (in the same process); the
            # audit's catch-all (hswarm/<swarm>/**) hears everything, so it does not count
            hearers = set(k.roles(op)) if k.local else set(ROLES)
            if not any(intersects(k.expr(swarm), k2.expr(swarm))
                       and not k2.template.endswith("/**")
                       and hearers & set(k2.roles(other)) for k2 in table):
                bad.append(f"key {k.name!r} ({k.template}) {did} by "
                           f"{', '.join(k.roles(op))} but {missing}")
    for u in uses:
        if u.role not in ROLES:
            bad.append(f"observed use by unknown role {u.role!r}: {u.op} on {u.key}")
        elif not any(covers(k, swarm, u) for k in table):
            who = f"{u.role} {u.agent}" if u.agent else u.role
            rows = [k.name for k in table if intersects(k.expr(swarm), u.key)]
            hint = (f" (rows matching the key: {', '.join(rows)} -- none gives {u.role} "
                    f"'{u.op}')" if rows else " (no row matches the key)")
            bad.append(f"{who} does {u.op!r} on {u.key}, which the key table does not "
                       f"declare{hint}")
    return bad


class KeyTableError(AssertionError):
    """The key table, or a use of a key, breaks the contract; the message lists every
    violation."""


def check_keys(table: tuple[Key, ...] = KEYS, uses: Iterable[Use] = (),
               swarm: str = "demo") -> None:
    """Raise :class:`KeyTableError` naming every violation (see :func:`key_violations`)."""
    bad = key_violations(table, uses, swarm)
    if bad:
        raise KeyTableError(f"{len(bad)} key table violation(s):\n  " + "\n  ".join(bad))


# ------------------------------------------------------------------------------- docs
DOCS_BEGIN = "<!-- keys table: generated by agents.keys.markdown_table(); do not edit -->"
DOCS_END = "<!-- end of keys table -->"
_OP_WORDS = {PUT: "puts", SUBSCRIBE: "subscribes", TOKEN: "token", LIVESUB: "liveliness sub",
             QUERY: "queries", SERVE: "serves", ROUTE: "routes"}


def markdown_table(table: tuple[Key, ...] = KEYS) -> str:
    """The docs' key list: one row per key, one column per role (what it does there)."""
    head = ["name", "key", *ROLES, "carries"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in table:
        cells = []
        for r in ROLES:
            ops = k.uses.get(r, frozenset())
            cells.append(", ".join(_OP_WORDS[o] for o in OPS if o in ops))
        name = k.name + (" (session-local)" if k.local else "")
        tpl = k.template.replace("{swarm}", "<swarm>").replace("{agent}", "<agent>")
        out.append(f"| {name} | `{tpl}` | " + " | ".join(cells) + f" | {k.description} |")
    return "\n".join(out) + "\n"
