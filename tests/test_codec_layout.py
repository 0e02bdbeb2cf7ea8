"""The codec's compiled message layouts (dbc.codec._Layout) give the bytes and values of cantools'
``Message.encode``/``decode_simple`` for every message of the matrix, on random frames."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import Codec, Receiver, Transmitter, _Layout

CODEC = Codec()
SPECS = sorted(CODEC.by_name.values(), key=lambda s: s.frame_id)


def test_every_message_of_the_matrix_has_a_layout():
    assert all(s.layout is not None for s in SPECS)


def _plain(spec) -> _Layout:
    """The message's layout without transmit rules or E2E roles: every signal's value as given."""
    return _Layout(spec.message)


def _values(draw, spec) -> dict[str, float]:
    """Physical values anywhere in each signal's raw range (also beyond its DBC range), on and off its grid."""
    out = {}
    for sig in spec.message.signals:
        lo_raw, hi_raw = ((-(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1) if sig.is_signed
                          else (0, 2 ** sig.length - 1))
        raw = draw(st.integers(lo_raw, hi_raw))
        frac = draw(st.sampled_from([0.0, 0.25, 0.5, -0.49]))
        v = (raw + frac) * sig.scale + sig.offset
        lo, hi = sorted((lo_raw * sig.scale + sig.offset, hi_raw * sig.scale + sig.offset))
        out[sig.name] = min(max(v, lo), hi) if not sig.is_float else v
        if draw(st.booleans()) and float(out[sig.name]).is_integer():
            out[sig.name] = int(out[sig.name])  # ints take cantools' integer path
    return out


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_encode_is_cantools_encode(data):
    spec = data.draw(st.sampled_from(SPECS))
    values = _values(data.draw, spec)
    assert _plain(spec).encode_frame(values, 0) == spec.message.encode(values, scaling=True, strict=False)


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_decode_is_cantools_decode(data):
    spec = data.draw(st.sampled_from(SPECS))
    frame = data.draw(st.binary(min_size=spec.message.length, max_size=spec.message.length))
    ours = spec.layout.decode(frame)
    theirs = spec.message.decode_simple(frame, decode_choices=False, scaling=True)
    assert list(ours) == list(theirs)  # same signals, same order
    for k, v in theirs.items():
        assert type(ours[k]) is type(v) and (ours[k] == v or (math.isnan(v) and math.isnan(ours[k]))), k


def test_a_choice_name_or_a_missing_signal_is_cantools_business():
    spec = CODEC.by_name["TCU_Status"]
    named = next(s for s in spec.message.signals if s.choices)
    raw, label = next(iter(named.choices.items()))
    values = {s.name: 0 for s in spec.message.signals}
    layout = _plain(spec)
    assert layout.encode_frame({**values, named.name: str(label)}, 0) is None  # the codec then asks cantools
    assert (spec.message.encode({**values, named.name: str(label)}, strict=False)
            == layout.encode_frame({**values, named.name: int(raw)}, 0))
    del values[named.name]
    with pytest.raises(KeyError):
        layout.encode_frame(values, 0)


def test_a_frame_checked_by_one_receiver_is_taken_by_another_without_recomputing_and_a_bad_one_is_not():
    """The second receiver of a PDU skips the CRC and the decode (the codec's memo) but still keeps its own
    counter and bookkeeping; a corrupted copy of a PDU is not the memo's and fails its CRC."""
    name = "VEH_Speeds"
    spec = CODEC.by_name[name]
    tx = Transmitter(CODEC, [name])
    values = {s: 1.0 for s in spec.payload}
    a, b = Receiver(CODEC, [name]), Receiver(CODEC, [name])
    fid, data = tx.encode(name, values)
    first, second = a.check(fid, data), b.check(fid, data)
    assert first == second and first[1] is not second[1]  # each receiver its own dict
    assert a.counts.ok == b.counts.ok == 1
    assert b.check(fid, data) is None and b.rejected == "repeat"
    fid, data2 = tx.encode(name, values)
    bad = bytes((data2[0] ^ 0x01,)) + data2[1:]
    assert a.check(fid, bad) is None and a.rejected == "crc"
    assert b.check(fid, data2) is not None and a.check(fid, data2) is not None  # then the good one


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_a_nodes_frame_is_the_rules_then_cantools_then_the_crc(data):
    """Codec.encode(strict=False) in one pass equals its definition: each value through its EncodeRule
    (NaN, infinities, out of range), CRC 0 and the counter, cantools' encode, then the CRC in byte 0."""
    from dbc.codec import profile2_crc

    spec = data.draw(st.sampled_from([s for s in SPECS if s.management is None]))
    values = {}
    for name in spec.payload:
        lo, hi = spec.limits[name]
        values[name] = data.draw(st.one_of(st.floats(lo - 0.1 * (hi - lo + 1), hi + 0.1 * (hi - lo + 1)),
                                           st.sampled_from([math.nan, math.inf, -math.inf, lo, hi])))
    counter = data.draw(st.integers(0, 40))
    ref = {n: (v if spec.rules[n].low <= v <= spec.rules[n].high else spec.rules[n].apply(v)) for n, v in values.items()}
    if spec.data_id is not None:
        ref.update(CRC=0, AliveCounter=counter & 0xF)
    raw = spec.message.encode(ref, scaling=True, strict=False)
    if spec.data_id is not None:
        raw = bytes((profile2_crc(raw, spec.data_ids[counter & 0xF]),)) + raw[1:]
    assert CODEC.encode(spec.name, values, counter, strict=False) == raw


def test_a_message_without_signals_decodes_as_cantools_does():
    import cantools
    empty = cantools.database.can.Message(frame_id=0x700, name="Empty", length=2, signals=[])
    layout = _Layout.of(empty)
    assert layout is not None
    assert layout.decode(b"\x00\x00") == empty.decode_simple(b"\x00\x00", decode_choices=False, scaling=True) == {}
    assert layout.encode_frame({}, 0) == empty.encode({}, scaling=True, strict=False)
