"""The wire protocol of the swarm: msgpack maps with a schema version, validated on receipt.

Messages (every map carries ``v``, the schema version, and ``swarm``):

* :class:`State` on ``hswarm/<swarm>/state`` (plant -> agents):
  ``v, swarm, step, t_ns, state: bin, policy_id``; ``state`` is the global state as raw
  little-endian float64 (8 bytes per variable, schema version 2; version 1 sent a list of
  floats, and a v1 peer and a v2 peer reject each other's messages as ``version``)
* :class:`Bits` on ``hswarm/<swarm>/bits/<agent>`` (one agent -> plant):
  ``v, swarm, step, agent, dims: [int], bits: int, margins: [float], policy_id, t_ns``;
  bit ``k`` of ``bits`` (LSB = 0) is the decision for global dimension ``dims[k]``, and
  ``margins[k] = H_k1(s) - H_k0(s)``; the two must agree (bit ``k`` is 1 iff ``margins[k] >
  0``, §4's rule with ties to 0), else the message is refused as ``inconsistent_bits``.
* :class:`PolicyChunk`, the replies of the queryable ``hswarm/<swarm>/policy``:
  ``v, swarm, policy_id, index, count, size, data: bin``.  A policy artifact is served in chunks
  because Zenoh's low-latency transport does not fragment messages (a single message must fit in
  one 64 KiB batch); the receiver joins the chunks and checks the hash against ``policy_id``.

Liveliness tokens live on ``hswarm/<swarm>/alive/<agent>``.  Every key is a row of the one
table :data:`agents.keys.KEYS`; the ``*_key`` functions here are built from it.

The hot path encodes with :class:`StatePacker` and :class:`BitsPacker`: the fields that never
change during a run (version, swarm, agent, dims, policy id) are packed once, and a message is
those bytes plus its few variable fields -- the same msgpack map :meth:`State.encode` writes.

:func:`decode` validates types, sizes, ranges and the version and raises exactly one
:class:`WireError` subclass per cause.  Receive loops never let it escape: they hand it to a
:class:`DropCounter`, which counts per cause and logs the first occurrence of each cause.
"""

from __future__ import annotations

import logging
import math
import re
import struct
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgpack
import numpy as np

from agents import keys

SCHEMA_VERSION = 2  # 2: binary float64 state (1: a list of floats)
MAX_MESSAGE_BYTES = 1 << 20  # no protocol message comes near this; bigger is garbage
MAX_STATE_LEN = 4096
MAX_DIMS = 4096  # dimension indices are below this (the chain at N = 16 has d = 128)
#: Dimensions one bits message (one agent) carries at most: its ``bits`` field is one msgpack
#: integer, and the plant assembles it in int64
MAX_GROUP_DIMS = 62
MAX_STEP = (1 << 63) - 1
CHUNK_BYTES = 32 * 1024  # policy chunk payload (well inside one 64 KiB batch)

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")

log = logging.getLogger("hswarm.wire")


# ------------------------------------------------------------------------------- errors
class WireError(ValueError):
    """A received message is invalid; ``cause`` names the reason (one subclass per cause)."""

    cause = "invalid"


class MalformedMessage(WireError):
    """Not a msgpack map (garbage, truncated, trailing bytes, too large)."""

    cause = "malformed"


class VersionMismatch(WireError):
    """The schema version ``v`` is not this build's :data:`SCHEMA_VERSION`."""

    cause = "version"


class MissingField(WireError):
    """A required field is absent."""

    cause = "missing_field"


class UnknownField(WireError):
    """A field this schema version does not define is present."""

    cause = "unknown_field"


class WrongType(WireError):
    """A field has the wrong type (e.g. a string where an integer belongs)."""

    cause = "wrong_type"


class BadSize(WireError):
    """A list has the wrong length (empty state, margins not matching dims, ...)."""

    cause = "bad_size"


class OutOfRange(WireError):
    """A value is outside its range (negative step, NaN state, bits >= 2^len(dims), ...)."""

    cause = "out_of_range"


class InconsistentBits(WireError):
    """The bits contradict their own margins: bit ``k`` must be 1 iff ``margins[k] > 0``."""

    cause = "inconsistent_bits"


# ------------------------------------------------------------------------------- keys
def check_name(name: str, what: str = "name") -> str:
    """Validate a swarm or agent name (a single key-expression chunk); return it."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"{what} {name!r} is invalid: use 1-64 characters from A-Z a-z 0-9 _ . -, "
            "starting with a letter or digit (it becomes one chunk of a Zenoh key)"
        )
    return name


def state_key(swarm: str) -> str:
    """Where the plant publishes the state (:data:`agents.keys.KEYS` row ``state``)."""
    return keys.expr("state", swarm)


def bits_key(swarm: str, agent: str) -> str:
    """Where ``agent`` publishes its bits (row ``bits``)."""
    return keys.expr("bits", swarm, agent)


def alive_key(swarm: str, agent: str) -> str:
    """``agent``'s liveliness token (row ``alive``)."""
    return keys.expr("alive", swarm, agent)


def chain_key(swarm: str, agent: str) -> str:
    """Where ``agent`` hears the bits decided before it (``--coordination sequential``)."""
    return keys.expr("chain", swarm, agent)


def policy_key(swarm: str) -> str:
    """The plant's policy queryable (row ``policy``)."""
    return keys.expr("policy", swarm)


def swap_key(swarm: str) -> str:
    """Where the plant announces a live policy swap (:class:`Swap`)."""
    return keys.expr("swap", swarm)


def admin_swap_key(swarm: str) -> str:
    """The plant's queryable for ``hswarm swap`` (payload: a policy artifact)."""
    return keys.expr("admin_swap", swarm)


def swarm_prefix(swarm: str) -> str:
    """``hswarm/<swarm>``, below which every key of the swarm lies."""
    return keys.swarm_prefix(swarm)


# ------------------------------------------------------------------------------- messages
_F64 = np.dtype("<f8")


def _f64(x) -> np.ndarray:
    """A read-only little-endian float64 copy of a state vector."""
    a = np.array(x, dtype="<f8").reshape(-1)
    a.setflags(write=False)
    return a


@dataclass(slots=True, eq=False)
class State:
    """The global state of one step, published by the plant (``state``: float64 vector)."""

    swarm: str
    step: int
    t_ns: int
    state: np.ndarray
    policy_id: str
    v: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if not (type(self.state) is np.ndarray and self.state.dtype == _F64):
            self.state = _f64(self.state)

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, State)
            and (self.swarm, self.step, self.t_ns, self.policy_id, self.v)
            == (other.swarm, other.step, other.t_ns, other.policy_id, other.v)
            and np.array_equal(self.state, other.state)
        )

    def encode(self) -> bytes:
        return msgpack.packb(
            {
                "v": self.v,
                "swarm": self.swarm,
                "step": self.step,
                "t_ns": self.t_ns,
                "state": self.state.tobytes(),
                "policy_id": self.policy_id,
            },
            use_bin_type=True,
        )


@dataclass(slots=True)
class Bits:
    """One agent's decisions for the dimensions it holds, for one step."""

    swarm: str
    step: int
    agent: str
    dims: tuple[int, ...]
    bits: int
    margins: tuple[float, ...]
    policy_id: str
    t_ns: int
    v: int = SCHEMA_VERSION

    def encode(self) -> bytes:
        return msgpack.packb(
            {
                "v": self.v,
                "swarm": self.swarm,
                "step": self.step,
                "agent": self.agent,
                "dims": list(self.dims),
                "bits": self.bits,
                "margins": list(self.margins),
                "policy_id": self.policy_id,
                "t_ns": self.t_ns,
            },
            use_bin_type=True,
        )

    def bit(self, k: int) -> int:
        """The decision (0/1) for ``dims[k]``."""
        return (self.bits >> k) & 1


@dataclass(slots=True)
class PolicyChunk:
    """One chunk of a serialised policy artifact (reply of the policy queryable)."""

    swarm: str
    policy_id: str
    index: int
    count: int
    size: int
    data: bytes = field(repr=False)
    v: int = SCHEMA_VERSION

    def encode(self) -> bytes:
        return msgpack.packb(
            {
                "v": self.v,
                "swarm": self.swarm,
                "policy_id": self.policy_id,
                "index": self.index,
                "count": self.count,
                "size": self.size,
                "data": self.data,
            },
            use_bin_type=True,
        )


@dataclass
class Swap:
    """The plant's announcement of a live policy swap: from step ``step`` on, states carry
    ``policy_id`` and only bits under it are accepted.  Repeated until the activation, so an
    agent that joins late still hears it."""

    swarm: str
    policy_id: str
    step: int
    v: int = SCHEMA_VERSION

    def encode(self) -> bytes:
        return msgpack.packb({"v": self.v, "swarm": self.swarm, "policy_id": self.policy_id,
                              "step": self.step}, use_bin_type=True)


def chunks(swarm: str, policy_id: str, blob: bytes, size: int = CHUNK_BYTES) -> list[PolicyChunk]:
    """Split a policy artifact into :class:`PolicyChunk` messages."""
    count = max(1, math.ceil(len(blob) / size))
    return [
        PolicyChunk(swarm, policy_id, i, count, len(blob), blob[i * size : (i + 1) * size])
        for i in range(count)
    ]


_U64 = struct.Struct(">Q")  # msgpack uint 64 (after the 0xcf marker), big-endian


class StatePacker:
    """Encodes the plant's ``State`` messages of one swarm and policy: the constant fields are
    packed once; ``pack(step, t_ns, s)`` appends the variable ones -- the same msgpack map as
    :meth:`State.encode`, with ``step`` and ``t_ns`` always in msgpack's 64-bit unsigned form
    (valid msgpack, any decoder reads it), so that :class:`StateReader` finds every field at a
    fixed offset."""

    def __init__(self, swarm: str, policy_id: str):
        p = msgpack.Packer(use_bin_type=True)
        self.head = b"\x86" + b"".join(
            p.pack(x) for x in ("v", SCHEMA_VERSION, "swarm", swarm, "policy_id", policy_id)
        )
        self._step = p.pack("step") + b"\xcf"
        self._t = p.pack("t_ns") + b"\xcf"
        self._state = p.pack("state")
        self._p = p

    def pack(self, step: int, t_ns: int, s: np.ndarray) -> bytes:
        return b"".join((self.head, self._step, _U64.pack(step), self._t, _U64.pack(t_ns),
                         self._state,
                         self._p.pack(np.ascontiguousarray(s, dtype="<f8").tobytes())))


class StateReader:
    """The agents' fast path for the states of one swarm and policy, as :class:`StatePacker`
    writes them: ``read(data) -> (step, state) | None``.

    A message that starts with exactly the packer's constant bytes (schema version, swarm and
    policy id already equal to the expected ones) has its step, time and state at fixed offsets:
    two integers and the float64 vector are read with ``struct``, the vector checked finite and
    of the expected length, the end of the message checked.  Anything else -- another encoding,
    another policy, a forgery, garbage -- returns ``None``, and the caller runs the full
    :func:`decode_state` for the exact cause, so nothing invalid passes and nothing valid is
    lost."""

    def __init__(self, swarm: str, policy_id: str):
        pk = StatePacker(swarm, policy_id)
        self._head = pk.head + pk._step
        self._o_t = len(self._head) + 8
        self._t = pk._t
        self._o_state = self._o_t + len(pk._t) + 8
        self._state = pk._state + b"\xc4"  # bin 8: up to 31 float64 variables
        self._o_data = self._o_state + len(self._state) + 1
        self._vec: struct.Struct | None = None

    def read(self, data: bytes) -> tuple[int, np.ndarray] | None:
        o_t, o_s, o_d = self._o_t, self._o_state, self._o_data
        if (not data.startswith(self._head) or data[o_t: o_s - 8] != self._t
                or data[o_s: o_d - 1] != self._state):
            return None
        n8 = data[o_d - 1]
        if len(data) != o_d + n8 or not n8 or n8 % 8:
            return None
        vec = self._vec
        if vec is None or vec.size != n8:
            vec = self._vec = struct.Struct(f"<{n8 // 8}d")
        if not all(map(math.isfinite, vec.unpack_from(data, o_d))):
            return None
        step = _U64.unpack_from(data, o_t - 8)[0]
        if step > MAX_STEP or _U64.unpack_from(data, o_s - 8)[0] > MAX_STEP:
            return None
        return step, np.frombuffer(data, dtype=_F64, count=n8 // 8, offset=o_d)


class BitsPacker:
    """Encodes one agent's ``Bits`` messages: ``pack(step, bits, margins, t_ns)`` (the same
    msgpack map as :meth:`Bits.encode`; the agent, dims, swarm and policy are packed once)."""

    def __init__(self, swarm: str, agent: str, dims: Sequence[int], policy_id: str):
        p = msgpack.Packer(use_bin_type=True)
        self._head = b"\x89" + b"".join(
            p.pack(x)
            for x in ("v", SCHEMA_VERSION, "swarm", swarm, "agent", agent, "dims", list(dims),
                      "policy_id", policy_id)
        )
        self._keys = tuple(p.pack(k) for k in ("step", "bits", "margins", "t_ns"))
        self._p = p

    def pack(self, step: int, bits: int, margins: Sequence[float], t_ns: int) -> bytes:
        k_step, k_bits, k_m, k_t = self._keys
        p = self._p
        return b"".join((self._head, k_step, p.pack(step), k_bits, p.pack(bits), k_m,
                         p.pack(list(margins)), k_t, p.pack(t_ns)))


# ------------------------------------------------------------------------------- decoding
_STATE_FIELDS = frozenset({"v", "swarm", "step", "t_ns", "state", "policy_id"})
_BITS_FIELDS = frozenset(
    {"v", "swarm", "step", "agent", "dims", "bits", "margins", "policy_id", "t_ns"}
)
_CHUNK_FIELDS = frozenset({"v", "swarm", "policy_id", "index", "count", "size", "data"})
_SWAP_FIELDS = frozenset({"v", "swarm", "policy_id", "step"})
KINDS = ("state", "bits", "policy_chunk", "swap")


def _unpack(data) -> dict:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MalformedMessage(f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise MalformedMessage(f"payload of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MalformedMessage(f"not a msgpack message ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise MalformedMessage(f"a message must be a msgpack map, got {type(obj).__name__}")
    return obj


def _fields(obj: dict, wanted: frozenset, kind: str) -> None:
    if obj.get("v") == SCHEMA_VERSION and obj.keys() == wanted and type(obj["v"]) is int:
        return  # the common case, in one comparison
    if "v" not in obj:
        raise MissingField(f"{kind} message has no schema version 'v'")
    v = obj["v"]
    if v != SCHEMA_VERSION or isinstance(v, bool):
        raise VersionMismatch(
            f"{kind} message has schema version {v!r}, this build speaks {SCHEMA_VERSION}: "
            "run the same hswarm version on every process of the swarm"
        )
    missing = wanted - obj.keys()
    if missing:
        raise MissingField(f"{kind} message lacks field(s) {sorted(missing)}")
    extra = obj.keys() - wanted
    if extra:
        raise UnknownField(f"{kind} message has unknown field(s) {sorted(map(str, extra))}")


def _int(obj: dict, key: str, lo: int, hi: int) -> int:
    x = obj[key]
    if type(x) is int and lo <= x <= hi:
        return x
    if not isinstance(x, int) or isinstance(x, bool):
        raise WrongType(f"field {key!r} must be an integer, got {type(x).__name__}")
    if not lo <= x <= hi:
        raise OutOfRange(f"field {key!r}={x} is outside [{lo}, {hi}]")
    return x


_SEEN: set[str] = set()  # names and ids already validated (the hot path sees the same few)


def _remember(x: str) -> None:
    if len(_SEEN) > 4096:
        _SEEN.clear()
    _SEEN.add(x)


def _name(obj: dict, key: str) -> str:
    x = obj[key]
    if type(x) is str and x in _SEEN:
        return x
    if not isinstance(x, str):
        raise WrongType(f"field {key!r} must be a string, got {type(x).__name__}")
    if not _NAME.match(x):
        raise OutOfRange(f"field {key!r}={x[:70]!r} is not a valid name")
    _remember(x)
    return x


def _policy_id(obj: dict) -> str:
    x = obj["policy_id"]
    if type(x) is str and x in _SEEN:
        return x
    if not isinstance(x, str):
        raise WrongType(f"field 'policy_id' must be a string, got {type(x).__name__}")
    if not _HEX64.match(x):
        raise OutOfRange(f"field 'policy_id'={x[:70]!r} is not a SHA-256 hex digest")
    _remember(x)
    return x


def _floats(obj: dict, key: str, lo: int, hi: int) -> tuple[float, ...]:
    xs = obj[key]
    if not isinstance(xs, list):
        raise WrongType(f"field {key!r} must be a list of numbers, got {type(xs).__name__}")
    if not lo <= len(xs) <= hi:
        raise BadSize(f"field {key!r} has {len(xs)} entries, expected {lo}..{hi}")
    try:  # fast path: all floats and finite (a NaN or inf makes the sum non-finite)
        if all(type(x) is float for x in xs) and math.isfinite(sum(xs)):
            return tuple(xs)
    except OverflowError:
        pass
    out = []
    for x in xs:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise WrongType(f"field {key!r} must hold numbers, found {type(x).__name__}")
        x = float(x)
        if not math.isfinite(x):
            raise OutOfRange(f"field {key!r} holds a non-finite number ({x})")
        out.append(x)
    return tuple(out)


def _state_vector(obj: dict) -> np.ndarray:
    x = obj["state"]
    if type(x) is not bytes:
        raise WrongType(
            f"field 'state' must be binary little-endian float64, got {type(x).__name__}"
            + (" (a list of floats is schema version 1)" if isinstance(x, list) else "")
        )
    n, rest = divmod(len(x), 8)
    if rest or not 1 <= n <= MAX_STATE_LEN:
        raise BadSize(
            f"field 'state' has {len(x)} bytes: need 8 per variable, 1..{MAX_STATE_LEN} variables"
        )
    if not all(map(math.isfinite, struct.unpack(f"<{n}d", x))):  # no numpy call: the hot path
        raise OutOfRange("field 'state' holds a non-finite number")
    return np.frombuffer(x, dtype=_F64)


def _decode_state(obj: dict) -> State:
    _fields(obj, _STATE_FIELDS, "state")
    return State(
        swarm=_name(obj, "swarm"),
        step=_int(obj, "step", 0, MAX_STEP),
        t_ns=_int(obj, "t_ns", 0, MAX_STEP),
        state=_state_vector(obj),
        policy_id=_policy_id(obj),
    )


def _decode_bits(obj: dict) -> Bits:
    _fields(obj, _BITS_FIELDS, "bits")
    dims = obj["dims"]
    if not isinstance(dims, list):
        raise WrongType(f"field 'dims' must be a list of integers, got {type(dims).__name__}")
    if not 1 <= len(dims) <= MAX_GROUP_DIMS:
        raise BadSize(f"field 'dims' has {len(dims)} entries, expected 1..{MAX_GROUP_DIMS}")
    for k in dims:
        if type(k) is int and 0 <= k < MAX_DIMS:
            continue
        if not isinstance(k, int) or isinstance(k, bool):
            raise WrongType(f"field 'dims' must hold integers, found {type(k).__name__}")
        if not 0 <= k < MAX_DIMS:
            raise OutOfRange(f"dimension {k} in 'dims' is outside [0, {MAX_DIMS})")
    if len(set(dims)) != len(dims):
        raise OutOfRange(f"field 'dims' repeats a dimension: {dims}")
    margins = _floats(obj, "margins", len(dims), len(dims))
    bits = _int(obj, "bits", 0, (1 << len(dims)) - 1)
    # §4's one decision rule (hswarm.policy._rule): bit k = 1 iff H_k1 > H_k0, i.e. iff
    # margins[k] > 0 (a margin of 0, or -0.0, goes with bit 0).  A message whose bits say one
    # thing and whose margins another cannot be voted on: which half would be the decision?
    want = 0
    for k, m in enumerate(margins):
        if m > 0.0:
            want |= 1 << k
    if want != bits:
        k = (want ^ bits).bit_length() - 1
        raise InconsistentBits(f"bit {k} (dimension {dims[k]}) is {(bits >> k) & 1} but its "
                               f"margin is {margins[k]!r}: bit k must be 1 iff margin k > 0")
    return Bits(
        swarm=_name(obj, "swarm"),
        step=_int(obj, "step", 0, MAX_STEP),
        agent=_name(obj, "agent"),
        dims=tuple(dims),
        bits=bits,
        margins=margins,
        policy_id=_policy_id(obj),
        t_ns=_int(obj, "t_ns", 0, MAX_STEP),
    )


def _decode_chunk(obj: dict) -> PolicyChunk:
    _fields(obj, _CHUNK_FIELDS, "policy_chunk")
    count = _int(obj, "count", 1, 1 << 20)
    data = obj["data"]
    if not isinstance(data, bytes):
        raise WrongType(f"field 'data' must be binary, got {type(data).__name__}")
    return PolicyChunk(
        swarm=_name(obj, "swarm"),
        policy_id=_policy_id(obj),
        index=_int(obj, "index", 0, count - 1),
        count=count,
        size=_int(obj, "size", 0, 1 << 40),
        data=data,
    )


def _decode_swap(obj: dict) -> Swap:
    _fields(obj, _SWAP_FIELDS, "swap")
    return Swap(swarm=_name(obj, "swarm"), policy_id=_policy_id(obj),
                step=_int(obj, "step", 0, MAX_STEP))


_DECODERS = {"state": _decode_state, "bits": _decode_bits, "policy_chunk": _decode_chunk,
             "swap": _decode_swap}


def decode(data, kind: str | None = None) -> State | Bits | PolicyChunk:
    """Decode and validate one message; ``kind`` is ``"state"``, ``"bits"``, ``"policy_chunk"``
    or ``None`` (inferred from the fields).  Raises a :class:`WireError` subclass."""
    obj = _unpack(data)
    if kind is None:
        kind = "bits" if "agent" in obj else "policy_chunk" if "data" in obj else "state"
    try:
        decoder = _DECODERS[kind]
    except KeyError:
        raise ValueError(f"kind={kind!r} is unknown: use one of {KINDS}") from None
    return decoder(obj)


def decode_state(data) -> State:
    return decode(data, "state")  # type: ignore[return-value]


def decode_bits(data) -> Bits:
    return decode(data, "bits")  # type: ignore[return-value]


def decode_chunk(data) -> PolicyChunk:
    return decode(data, "policy_chunk")  # type: ignore[return-value]


def decode_swap(data) -> Swap:
    return decode(data, "swap")  # type: ignore[return-value]


# ------------------------------------------------------------------------------- counting
class DropCounter:
    """Counts dropped messages per cause; logs the first message of every cause once."""

    def __init__(self, logger: logging.Logger | None = None):
        self.counts: Counter[str] = Counter()
        self._log = logger or log

    def drop(self, cause: str | WireError, detail: str = "", key: str = "") -> None:
        """Count one dropped message (a :class:`WireError` or a cause name)."""
        if isinstance(cause, WireError):
            detail = detail or str(cause)
            cause = cause.cause
        self.counts[cause] += 1
        if self.counts[cause] == 1:
            where = f" on {key}" if key else ""
            self._log.warning(
                "dropping invalid message%s (%s): %s; further '%s' drops are only counted",
                where,
                cause,
                detail,
                cause,
            )

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))


# ------------------------------------------------------------------------------- dimensions
def parse_dims(text: str) -> list[int]:
    """``"8-15"`` / ``"0,3,5-7"`` -> the list of distinct dimension indices, in the given order."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise ValueError(
            f"--dims {text!r} is invalid: give ranges and indices like 8-15 or 0,3,5-7"
        ) from None
    if not out or len(set(out)) != len(out) or min(out) < 0:
        raise ValueError(f"--dims {text!r} must name distinct non-negative dimensions")
    if max(out) >= MAX_DIMS:
        raise ValueError(f"--dims {text!r}: dimensions must be below {MAX_DIMS}")
    if len(out) > MAX_GROUP_DIMS:
        raise ValueError(f"--dims {text!r} names {len(out)} dimensions: one agent holds at most "
                         f"{MAX_GROUP_DIMS} (its bits are one 64-bit integer on the wire); "
                         "split them over more agents")
    return out


def format_dims(dims) -> str:
    """The inverse of :func:`parse_dims` (compact ranges)."""
    dims = list(dims)
    parts, i = [], 0
    while i < len(dims):
        j = i
        while j + 1 < len(dims) and dims[j + 1] == dims[j] + 1:
            j += 1
        parts.append(str(dims[i]) if i == j else f"{dims[i]}-{dims[j]}")
        i = j + 1
    return ",".join(parts)


def parse_groups(text: str) -> list[list[int]]:
    """``"0-7;8-15"`` -> one dimension list per agent (``;`` separates the agents)."""
    groups = [parse_dims(g) for g in str(text).split(";") if g.strip()]
    if not groups:
        raise ValueError(f"--groups {text!r} names no group: give e.g. '0-7;8-15'")
    return groups
