"""The codec's compiled message layouts (dbc.codec._Layout) give the bytes and values of cantools'
``Message.encode``/``decode_simple`` for every message of the matrix, on random frames."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import Codec, Receiver, Transmitter

CODEC = Codec()
SPECS = sorted(CODEC.by_name.values(), key=lambda s: s.frame_id)


def test_every_message_of_the_matrix_has_a_layout():
    assert all(s.layout is not None for s in SPECS)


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
    assert spec.layout.encode(values) == spec.message.encode(values, scaling=True, strict=False)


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
    assert spec.layout.encode({**values, named.name: str(label)}) is None  # the codec then asks cantools
    assert (spec.message.encode({**values, named.name: str(label)}, strict=False)
            == spec.layout.encode({**values, named.name: int(raw)}))
    del values[named.name]
    with pytest.raises(KeyError):
        spec.layout.encode(values)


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
