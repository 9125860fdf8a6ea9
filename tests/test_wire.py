"""The wire protocol: round trips, and one WireError subclass per cause of invalidity."""

from __future__ import annotations

import logging

import msgpack
import numpy as np
import pytest

from agents import wire

PID = "ab" * 32


def _f64(*xs: float) -> bytes:
    return np.asarray(xs, dtype="<f8").tobytes()


def _state(**kw) -> dict:
    d = {"v": 2, "swarm": "s1", "step": 3, "t_ns": 10, "state": _f64(0.0, 1.5), "policy_id": PID}
    d.update(kw)
    return d


def _bits(**kw) -> dict:
    d = {
        "v": 2,
        "swarm": "s1",
        "step": 3,
        "agent": "agent_0",
        "dims": [8, 9, 10],
        "bits": 0b101,
        "margins": [1.0, -2.0, 0.5],
        "policy_id": PID,
        "t_ns": 11,
    }
    d.update(kw)
    return d


def _pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def test_round_trips() -> None:
    s = wire.State("s1", 7, 123, (0.25, -1.0), PID)
    assert wire.decode(s.encode()) == s
    assert wire.decode_state(s.encode()) == s
    b = wire.Bits("s1", 7, "agent_3", (3, 1), 0b10, (-0.5, 2.0), PID, 99)
    assert wire.decode(b.encode()) == b
    assert b.bit(0) == 0 and b.bit(1) == 1
    blob = bytes(range(256)) * 300
    parts = wire.chunks("s1", PID, blob, size=10_000)
    assert len(parts) == 8
    back = [wire.decode(p.encode()) for p in parts]
    assert b"".join(p.data for p in back) == blob and all(p.size == len(blob) for p in back)
    assert wire.decode(s.encode()).state.tolist() == [0.25, -1.0]
    assert wire.decode(s.encode()) != wire.State("s1", 7, 123, (0.25, -1.5), PID)


def test_packers_write_the_same_messages_as_encode() -> None:
    """The hot path's pre-packed encoders are byte-compatible with the dataclasses' encode:
    the same msgpack map, decoded and validated by the same decoder."""
    s = np.array([0.1, -2.5, 3e-9, 7.0])
    st = wire.decode_state(wire.StatePacker("s1", PID).pack(42, 5, s))
    assert st == wire.State("s1", 42, 5, s, PID)
    assert msgpack.unpackb(wire.StatePacker("s1", PID).pack(42, 5, s)) == msgpack.unpackb(
        wire.State("s1", 42, 5, s, PID).encode())
    pack = wire.BitsPacker("s1", "agent_3", (8, 9, 10), PID).pack
    b = wire.decode_bits(pack(7, 0b101, [1.0, -2.0, 0.5], 11))
    assert b == wire.Bits("s1", 7, "agent_3", (8, 9, 10), 0b101, (1.0, -2.0, 0.5), PID, 11)
    with pytest.raises(wire.OutOfRange):  # the packer does not validate; the decoder does
        wire.decode_bits(pack(7, 0b1000, [1.0, -2.0, 0.5], 11))


def test_dims_and_groups_parse_and_format() -> None:
    assert wire.parse_dims("0,3,5-7") == [0, 3, 5, 6, 7]
    assert wire.format_dims([0, 3, 5, 6, 7]) == "0,3,5-7"
    assert wire.parse_groups("0-7;8-15") == [list(range(8)), list(range(8, 16))]
    assert wire.parse_dims("120-127") == list(range(120, 128))  # the chain at N = 16
    for bad in ("", "a", "3-1", "1,1", "-1", str(wire.MAX_DIMS), "0-62"):  # 63 in one agent
        with pytest.raises(ValueError, match="--dims"):
            wire.parse_dims(bad)
    with pytest.raises(ValueError, match="no group"):
        wire.parse_groups(" ; ")


@pytest.mark.parametrize(
    "payload, error",
    [
        (b"\xc1garbage", wire.MalformedMessage),
        (b"", wire.MalformedMessage),
        (_pack([1, 2, 3]), wire.MalformedMessage),
        (_pack(_state())[:-3], wire.MalformedMessage),
        (b"\x00" * (wire.MAX_MESSAGE_BYTES + 1), wire.MalformedMessage),
        (_pack(_state(v=3)), wire.VersionMismatch),
        (_pack(_state(v=1, state=[0.0, 1.5])), wire.VersionMismatch),  # a peer of schema v1
        (_pack(_state(v=True)), wire.VersionMismatch),
        (_pack({k: v for k, v in _state().items() if k != "v"}), wire.MissingField),
        (_pack({k: v for k, v in _state().items() if k != "step"}), wire.MissingField),
        (_pack(_state(extra=1)), wire.UnknownField),
        (_pack(_state(step="3")), wire.WrongType),
        (_pack(_state(step=True)), wire.WrongType),
        (_pack(_state(state="1,2")), wire.WrongType),
        (_pack(_state(state=[1.0, 2.0])), wire.WrongType),  # v1's list under v2
        (_pack(_state(state="ab" * 8)), wire.WrongType),  # text, not binary
        (_pack(_state(policy_id=5)), wire.WrongType),
        (_pack(_state(state=b"")), wire.BadSize),
        (_pack(_state(state=b"\x00" * 12)), wire.BadSize),  # not a multiple of 8 bytes
        (_pack(_state(state=_f64(*[0.0] * (wire.MAX_STATE_LEN + 1)))), wire.BadSize),
        (_pack(_state(step=-1)), wire.OutOfRange),
        (_pack(_state(state=_f64(float("nan")))), wire.OutOfRange),
        (_pack(_state(state=_f64(1.0, float("inf")))), wire.OutOfRange),
        (_pack(_state(policy_id="nothex")), wire.OutOfRange),
        (_pack(_state(swarm="a/b")), wire.OutOfRange),
    ],
)
def test_state_causes(payload: bytes, error: type) -> None:
    with pytest.raises(error) as info:
        wire.decode(payload, "state")
    assert type(info.value) is error and info.value.cause == error.cause
    assert isinstance(info.value, wire.WireError)


@pytest.mark.parametrize(
    "fields, error",
    [
        ({"bits": 8}, wire.OutOfRange),  # 3 dims -> bits < 8
        ({"bits": -1}, wire.OutOfRange),
        ({"dims": [8, 8, 9]}, wire.OutOfRange),
        ({"dims": [8, 9, wire.MAX_DIMS]}, wire.OutOfRange),
        ({"dims": [8, 9, "a"]}, wire.WrongType),
        ({"dims": 8}, wire.WrongType),
        ({"dims": []}, wire.BadSize),
        ({"margins": [1.0, 2.0]}, wire.BadSize),
        ({"margins": [1.0, 2.0, float("nan")]}, wire.OutOfRange),
        ({"agent": "a*b"}, wire.OutOfRange),
        ({"agent": 3}, wire.WrongType),
        ({"bits": 1.0}, wire.WrongType),
    ],
)
def test_bits_causes(fields: dict, error: type) -> None:
    with pytest.raises(error):
        wire.decode(_pack(_bits(**fields)), "bits")


def test_kind_inferred_and_unknown_kind() -> None:
    assert isinstance(wire.decode(_pack(_bits())), wire.Bits)
    assert isinstance(wire.decode(_pack(_state())), wire.State)
    with pytest.raises(ValueError, match="kind"):
        wire.decode(_pack(_state()), "hello")


def test_names_and_keys() -> None:
    assert wire.check_name("agent_12") == "agent_12"
    for bad in ("", "a/b", "*", "_lead", "x" * 65, "a b"):
        with pytest.raises(ValueError, match="invalid"):
            wire.check_name(bad)
    assert wire.state_key("s") == "hswarm/s/state"
    assert wire.bits_key("s", "a") == "hswarm/s/bits/a"
    assert wire.alive_key("s", "a") == "hswarm/s/alive/a"
    assert wire.policy_key("s") == "hswarm/s/policy"


def test_drop_counter_counts_per_cause_and_logs_once(caplog) -> None:
    c = wire.DropCounter()
    with caplog.at_level(logging.WARNING, logger="hswarm.wire"):
        for payload in (b"junk", b"junk2", _pack(_state(v=9))):
            try:
                wire.decode(payload, "state")
            except wire.WireError as exc:
                c.drop(exc, key="hswarm/s/state")
        c.drop("wrong_step")
        c.drop("wrong_step")
    assert c.as_dict() == {"malformed": 2, "version": 1, "wrong_step": 2}
    assert c.total == 5
    assert len(caplog.records) == 3  # one per cause


def test_state_reader_is_the_decoder_on_the_packers_messages() -> None:
    """The agents' fast path reads exactly what decode_state reads from the plant's messages,
    and hands everything else (other encodings, policies, damage) back to the decoder."""
    pk, rd = wire.StatePacker("s1", PID), wire.StateReader("s1", PID)
    rng = np.random.default_rng(0)
    for step in (0, 1, 200, 70_000, 2**40):
        s = rng.normal(size=4)
        msg = pk.pack(step, 1_700_000_000_000_000_000, s)
        got = rd.read(msg)
        st = wire.decode_state(msg)
        assert got is not None and got[0] == st.step == step
        np.testing.assert_array_equal(got[1], st.state)
        np.testing.assert_array_equal(got[1], s)
    good = pk.pack(5, 10, np.zeros(3))
    assert rd.read(wire.State("s1", 5, 10, np.zeros(3), PID).encode()) is None  # other encoding
    assert wire.StateReader("s1", "cd" * 32).read(good) is None  # another policy
    assert wire.StateReader("s2", PID).read(good) is None  # another swarm
    assert rd.read(good[:-1]) is None and rd.read(good + b"\x00") is None  # cut, trailing
    assert rd.read(pk.pack(5, 10, np.array([1.0, np.nan]))) is None  # non-finite
    assert rd.read(pk.pack(wire.MAX_STEP + 1, 10, np.zeros(2))) is None  # out of range
    accepted = 0
    for i in range(len(good)):  # a damaged byte: the reader accepts only what the decoder does
        for flip in (0xFF, 0x01):
            bad = bytearray(good)
            bad[i] ^= flip
            r = rd.read(bytes(bad))
            if r is None:
                continue
            accepted += 1
            st = wire.decode_state(bytes(bad))  # raises if the reader let garbage through
            assert (st.swarm, st.policy_id, st.step) == ("s1", PID, r[0])
            np.testing.assert_array_equal(st.state, r[1])
    assert 0 < accepted <= 2 * (8 + 8 + 3 * 8)  # only the step, time and state payload bytes
