"""Every message type round-trips through the wire format; random bytes raise the one error type."""

from __future__ import annotations

import contextlib
from typing import Any

import msgspec
import msgspec.inspect as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from edge.messages import (
    MESSAGE_TYPES,
    Array,
    LidarScan,
    Message,
    MessageDecodeError,
    decode,
    decode_any,
    encode,
    to_jsonable,
)

_DTYPES = ["uint8", "int16", "int32", "uint32", "float32", "float64", "bool", "int64"]


def arrays() -> st.SearchStrategy[Array]:
    return st.sampled_from(_DTYPES).flatmap(
        lambda dt: hnp.arrays(
            dtype=np.dtype(dt),
            shape=hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=5),
            elements=hnp.from_dtype(np.dtype(dt), allow_nan=False) if dt.startswith("float") else None,
        ).map(Array.from_numpy)
    )


def strategy_for(t: mi.Type) -> st.SearchStrategy[Any]:
    if isinstance(t, mi.StructType):
        if t.cls is Array:
            return arrays()
        fields = {f.name: strategy_for(f.type) for f in t.fields if f.name != "schema"}
        return st.builds(t.cls, **fields)
    if isinstance(t, mi.UnionType):
        return st.one_of([strategy_for(x) for x in t.types])
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.IntType):
        return st.integers(-(2**63), 2**63 - 1)
    if isinstance(t, mi.FloatType):
        return st.floats(allow_nan=False)
    if isinstance(t, mi.StrType):
        return st.text(max_size=20)
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.BytesType):
        return st.binary(max_size=64)
    if isinstance(t, mi.LiteralType):
        return st.sampled_from(t.values)
    if isinstance(t, mi.ListType):
        return st.lists(strategy_for(t.item_type), max_size=4)
    if isinstance(t, mi.DictType):
        return st.dictionaries(st.text(max_size=8), strategy_for(t.value_type), max_size=4)
    if isinstance(t, mi.TupleType):
        return st.tuples(*[strategy_for(x) for x in t.item_types])
    raise AssertionError(f"no strategy for {t}")


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, Array) and isinstance(b, Array):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a.to_numpy(), b.to_numpy())
    if isinstance(a, msgspec.Struct):
        return type(a) is type(b) and all(_equal(getattr(a, f), getattr(b, f)) for f in a.__struct_fields__)
    return bool(a == b)


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_round_trip(cls: type[Message], data: st.DataObject) -> None:
    msg = data.draw(strategy_for(mi.type_info(cls)))
    wire = encode(msg)
    back = decode(wire, cls)
    assert _equal(msg, back)
    assert _equal(decode_any(wire), msg)
    to_jsonable(back)  # never fails on a valid message


@settings(max_examples=300, deadline=None)
@given(blob=st.binary(max_size=256))
def test_random_bytes_raise_the_one_error(blob: bytes) -> None:
    for cls in MESSAGE_TYPES:
        with contextlib.suppress(MessageDecodeError):
            decode(blob, cls)
    with contextlib.suppress(MessageDecodeError):
        decode_any(blob)


def _scan() -> LidarScan:
    n = 58_000
    xyz = np.random.default_rng(1).normal(size=(n, 3)).astype(np.float32)
    u8 = np.zeros(n, np.uint8)
    return LidarScan(
        stamp_ns=1,
        recv_mono_ns=2,
        seq=3,
        source="t",
        model="VLP-32C",
        return_mode="strongest",
        xyz=Array.from_numpy(xyz),
        t_offset_s=Array.from_numpy(np.zeros(n, np.float32)),
        ring=Array.from_numpy(u8),
        intensity=Array.from_numpy(u8),
        return_type=Array.from_numpy(u8),
    )


def test_large_scan_round_trips_exactly() -> None:
    scan = _scan()
    back = decode(encode(scan), LidarScan)
    assert back.xyz.shape == (58_000, 3)
    assert np.array_equal(back.xyz.to_numpy(), scan.xyz.to_numpy())


def test_array_size_mismatch_is_a_decode_error() -> None:
    scan = _scan()
    raw = msgspec.msgpack.decode(encode(scan))
    raw["xyz"]["shape"] = [58_001, 3]
    with pytest.raises(MessageDecodeError, match="needs"):
        decode(msgspec.msgpack.encode(raw), LidarScan)


def test_wrong_type_and_wrong_schema_are_decode_errors() -> None:
    from edge.messages import GnssFix

    wire = encode(_scan())
    with pytest.raises(MessageDecodeError, match="GnssFix"):
        decode(wire, GnssFix)
    raw = msgspec.msgpack.decode(wire)
    raw["schema"] = 99
    with pytest.raises(MessageDecodeError, match="schema version 99"):
        decode(msgspec.msgpack.encode(raw), LidarScan)


def test_big_endian_input_is_stored_little_endian() -> None:
    a = Array.from_numpy(np.arange(4, dtype=">i4"))
    assert a.data == np.arange(4, dtype="<i4").tobytes()
    assert a.to_numpy().tolist() == [0, 1, 2, 3]
