"""The checked decoder refuses a list or map beyond its field's limit without building it
(common.messages._read_map), with the verdict it gave when it built everything: the same
error class, reason tag, field and message, and every payload it accepted accepted as the
same message. The oracle is the decoder as it was: the payload unpacked whole, then the
same checks (``_check(_unpack(payload))``). A change that breaks one verdict fails here: the
compiled codec's test (test_fastwire) compares it with the checked path, which this changed."""

from __future__ import annotations

import random
import sys

import msgpack
import pytest

from common import fastwire
from common.errors import DecodeError
from common.messages import (
    EARLY_MIN_BYTES,
    SCHEMAS,
    _check,
    _decode_checked,
    _limited,
    _read_map,
    _Unbuilt,
    _UnbuiltMap,
    _unpack,
    decode,
)
from tests.test_fuzz import WIRE, hostile

needs_msgspec = pytest.mark.skipif(not fastwire.AVAILABLE, reason="the compiled codec is off")


def verdict(fn, payload: bytes, expect: type | None):
    """A decoder's word: the message, or (error class, reason, field, text)."""
    try:
        return fn(payload, expect)
    except DecodeError as exc:
        return type(exc), exc.reason, exc.field, str(exc)


def built(payload: bytes, expect: type | None):
    """The decoder as it was: every container built, then checked."""
    return _check(_unpack(payload), expect)


def agree(payload: bytes, expect: type | None, public: bool = True):
    """The decoder's verdict, once it is shown equal to the oracle's (and, with ``public``, to
    what a receiver sees: test_fastwire compares that with the checked path on its corpus)."""
    want = verdict(built, payload, expect)
    assert verdict(_decode_checked, payload, expect) == want, payload[:80]
    if public:
        assert verdict(decode, payload, expect) == want, payload[:80]
    return want


def early(payload: bytes, expect: type | None) -> dict | None:
    """What the early path reads the payload as, where :func:`_decode_checked` takes it."""
    return _read_map(payload, expect) if len(payload) >= EARLY_MIN_BYTES else None


def pack(d: dict) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def sample_value(name: str, field: str, spec, n: int):
    """A value of ``n`` valid items (distinct keys) for the container field of a sample."""
    if spec.kind.startswith("map"):
        return {f"k{i}": i for i in range(n)}
    if spec.kind == "list_str":
        return [f"s{i}" for i in range(n)]
    items = WIRE[name][field] or [_ITEM[field]]
    return [items[0]] * n


_ITEM = {"signals": {"id": "s-1", "state": "red", "stop_line": b"\x00" * 16, "remain_s": 1.0}}

LIMITED = [(name, field, spec) for name, cls in sorted(SCHEMAS.items()) for field, spec in _limited(cls).items()]


@needs_msgspec
@pytest.mark.parametrize(("name", "field", "spec"), LIMITED, ids=[f"{n}.{f}" for n, f, _ in LIMITED])
def test_at_the_limit_accepted_past_it_refused_unbuilt_with_the_same_verdict(name, field, spec):
    cls = SCHEMAS[name]
    pad = {"pad": b"\x00" * EARLY_MIN_BYTES}  # an unknown key: every payload long enough for the early path
    at = pack({**WIRE[name], field: sample_value(name, field, spec, spec.max_len), **pad})
    assert isinstance(agree(at, cls), cls)
    assert _read_map(at, cls) is None and _read_map(at, None) is None  # nothing beyond a limit: unpacked whole
    past = pack({**WIRE[name], field: sample_value(name, field, spec, spec.max_len + 1), **pad})
    for expect in (cls, None):
        want = agree(past, expect)
        assert want[1:3] == ("oversize", field), want
        data = early(past, expect)  # the early refusal took it: the container was not built
        assert type(data[field]) is (_UnbuiltMap if spec.kind.startswith("map") else _Unbuilt)
        assert len(data[field]) == spec.max_len + 1 and not list(data[field])
    short = pack({**WIRE[name], field: sample_value(name, field, spec, spec.max_len + 1)})
    if len(short) < EARLY_MIN_BYTES:  # unpacked whole, the same verdict
        assert agree(short, cls) == want and early(short, cls) is None


@needs_msgspec
def test_a_map_counts_its_distinct_keys():
    """A map header of 4097 entries, one key twice: 4096 keys, accepted as before."""
    cls = SCHEMAS["Health"]
    entries = b"".join(pack(f"k{i}") + pack(i) for i in range(4096)) + pack("k0") + pack(7)
    body = {**WIRE["Health"]}
    del body["counters"]
    head = msgpack.Packer().pack_map_header(len(body) + 1)
    payload = head + b"".join(pack(k) + pack(v) for k, v in body.items()) + pack("counters") + \
        msgpack.Packer().pack_map_header(4097) + entries
    msg = agree(payload, cls)
    assert isinstance(msg, cls) and len(msg.counters) == 4096 and msg.counters["k0"] == 7


def _objects(item: bytes, n: int = 2001) -> bytes:
    """An ObjectList payload whose ``objects`` is ``n`` copies of the packed ``item``."""
    body = {k: v for k, v in WIRE["ObjectList"].items() if k != "objects"}
    return (msgpack.Packer().pack_map_header(len(body) + 1) + b"".join(pack(k) + pack(v) for k, v in body.items())
            + pack("objects") + msgpack.Packer().pack_array_header(n) + item * n)


DET = pack(WIRE["ObjectList"]["objects"][0])
BAD_ITEMS = {  # over-long lists whose items msgpack refuses (or the checks would): still the built verdict
    "bad UTF-8 in a string": DET.replace(b"\xaapedestrian", b"\xaa" + b"\xff" * 10),
    "an int map key": DET[:1].replace(b"\x89", b"\x8a") + DET[1:] + b"\x01\x02",
    "a bad timestamp": DET[:1].replace(b"\x89", b"\x8a") + DET[1:] + pack("t") + b"\xc7\x03\xff\x00\x00\x00",
    "an unknown key": DET[:1].replace(b"\x89", b"\x8a") + DET[1:] + pack("extra") + pack(1),
    "an item out of range": DET.replace(pack(270.0), pack(999.0)),
    "a list item": pack([1, 2]),
}


@needs_msgspec
@pytest.mark.parametrize("case", sorted(BAD_ITEMS))
def test_over_long_lists_of_bad_items_keep_their_verdict(case):
    payload = _objects(BAD_ITEMS[case])
    for expect in (SCHEMAS["ObjectList"], None):
        want = agree(payload, expect)
        reason = "malformed" if case in ("bad UTF-8 in a string", "an int map key", "a bad timestamp") else "oversize"
        assert want[1] == reason, (case, want)


@needs_msgspec
def test_what_comes_before_or_around_an_over_long_list_keeps_its_verdict():
    ol = SCHEMAS["ObjectList"]
    payload = _objects(DET)
    assert agree(payload, ol)[1:3] == ("oversize", "objects")
    assert agree(payload + b"\x00", ol)[1] == "malformed"  # trailing bytes
    int_key = msgpack.Packer().pack_map_header(len(WIRE["ObjectList"]) + 1) + payload[1:] + b"\x01\x02"
    assert agree(int_key, ol)[1] == "malformed"  # a top-level key msgpack's strict_map_key refuses
    assert agree(payload[:-1], ol)[1] == "malformed"  # cut short
    wrong = _objects(DET).replace(pack("ObjectList"), pack("ObjectLisx"))
    assert agree(wrong, ol)[1:3] == ("schema", "schema") and agree(wrong, None)[1] == "schema"
    assert agree(_objects(DET).replace(pack("v") + pack(1), pack("v") + pack(2)), ol)[1:3] == ("schema", "v")
    assert agree(payload, SCHEMAS["SiteMap"])[1] == "schema"
    # SiteMap's routes come after its site: a bad site is the verdict, not the routes' length
    sm = SCHEMAS["SiteMap"]
    routes = [WIRE["SiteMap"]["routes"][0]] * 1001
    assert agree(pack({**WIRE["SiteMap"], "routes": routes}), sm)[1:3] == ("oversize", "routes")
    assert agree(pack({**WIRE["SiteMap"], "routes": routes, "site": 5}), sm)[1:3] == ("wrong_type", "site")
    assert agree(pack({**WIRE["SiteMap"], "routes": routes, "static": [[1]] * 10_001}), sm)[1:3] == \
        ("oversize", "routes")
    # the key twice: the last one counts, the first must still be valid msgpack
    body = {k: v for k, v in WIRE["ObjectList"].items()}
    twice = msgpack.Packer().pack_map_header(len(body) + 1) + pack("objects") + \
        msgpack.Packer().pack_array_header(2001) + DET * 2001 + b"".join(pack(k) + pack(v) for k, v in body.items())
    assert isinstance(agree(twice, ol), ol)
    # the schema after the list (no class known when it is read) and an unknown key holding a long list
    late = {k: v for k, v in WIRE["ObjectList"].items() if k not in ("schema", "v")}
    late["objects"] = [WIRE["ObjectList"]["objects"][0]] * 2001
    assert agree(pack({**late, "schema": "ObjectList", "v": 1}), None)[1:3] == ("oversize", "objects")
    assert isinstance(agree(pack({**WIRE["ObjectList"], "junk": [1] * 50_000}), ol), ol)
    # two schemas: the later one of another class decides, and its checks see the real list
    signals = [_ITEM["signals"]] * 257
    two = pack({"schema": "WorldTruth", "v": 1, "signals": signals, "actors": [], "schema2": 0})
    two = two.replace(pack("schema2") + pack(0), pack("schema") + pack("SignalState"))
    assert agree(two, None)[1:3] == ("oversize", "signals")
    assert _read_map(two, None) is None  # a key given twice: unpacked whole


@needs_msgspec
def test_deep_nesting_at_msgpacks_limit_keeps_its_verdict():
    """msgpack refuses a document nested deeper than its stack; a value read alone is one level
    shallower than in the document, so the early path checks the document's depth first."""
    ol = SCHEMAS["ObjectList"]
    for depth in (1021, 1022, 1023, 1024):
        deep = pack("deep") + b"\x91" * depth + b"\xc0"
        head = msgpack.Packer().pack_map_header(len(WIRE["ObjectList"]) + 1)
        body = b"".join(pack(k) + pack(v) for k, v in WIRE["ObjectList"].items() if k != "objects")
        payload = head + body + deep + pack("objects") + msgpack.Packer().pack_array_header(2001) + DET * 2001
        agree(payload, ol)
        agree(payload, None)
        # nested beyond Python's recursion limit, which msgspec's skip hits first: a DecodeError still
        small = b"\x82" + pack({"schema": "ObjectList"})[1:] + deep
        for expect in (ol, None):
            assert issubclass(agree(small, expect)[0], DecodeError)


@needs_msgspec
def test_the_fuzz_corpus_gets_the_built_verdicts():
    """The fuzz mutator's payloads that are long enough to take the early path."""
    taken = 0
    for name, cls in sorted(SCHEMAS.items()):
        rng = random.Random(f"limits:{name}")
        for _ in range(150):
            payload = hostile(rng, name)
            if len(payload) < EARLY_MIN_BYTES:
                continue
            for expect in (cls, None):
                agree(payload, expect, public=False)
                data = early(payload, expect) or {}
                unbuilt = [k for k, v in data.items() if type(v) in (_Unbuilt, _UnbuiltMap)]
                taken += bool(unbuilt)
                if data and not unbuilt:
                    assert pack(data) == pack(_unpack(payload))  # the same values (NaN too)
    assert taken >= 15, taken  # the corpus reaches the early path (20 of its payloads here)


@needs_msgspec
def test_the_early_path_vouches_only_for_what_msgpack_reads_whole():
    """None wherever unpacking the payload whole fails, else the same map (the over-long list
    aside): msgspec's look at the top map turns most of these away, msgpack's unpack of each
    value the rest."""
    ol = SCHEMAS["ObjectList"]
    payload = _objects(DET)
    head = msgpack.Packer().pack_map_header(len(WIRE["ObjectList"]) + 1)
    for bad in (payload + b"\x00", payload[:-1],  # trailing bytes, cut short
                head + payload[1:] + b"\x01\x02",  # a top-level key strict_map_key refuses
                head + payload[1:] + pack("bad") + b"\xa2\xff\xfe",  # bad UTF-8 beside the list
                head + payload[1:] + pack("t") + b"\xc7\x03\xff\x00\x00\x00",  # a bad timestamp beside it
                _objects(BAD_ITEMS["bad UTF-8 in a string"])):
        with pytest.raises(DecodeError):
            _unpack(bad)
        assert _read_map(bad, ol) is None
    # msgspec skips a value as deep as Python's recursion limit lets it; beyond, msgpack's own
    # limit counts the top map too (1024 levels in all)
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(5000)
    try:
        too_deep = head + payload[1:] + pack("deep") + b"\x91" * 1024 + b"\xc0"
        with pytest.raises(DecodeError):
            _unpack(too_deep)
        assert fastwire.raw_map(too_deep) is not None and _read_map(too_deep, ol) is None
        deep = head + payload[1:] + pack("deep") + b"\x91" * 1023 + b"\xc0"
        data, whole = _read_map(deep, ol), _unpack(deep)
    finally:
        sys.setrecursionlimit(limit)
    assert type(data["objects"]) is _Unbuilt and len(data["objects"]) == len(whole["objects"]) == 2001
    assert pack({**data, "objects": []}) == pack({**whole, "objects": []})
    bytes_key = head + payload[1:] + b"\xc4\x03key" + pack(1)  # strict_map_key takes it, msgspec does not
    assert _read_map(bytes_key, ol) is None and agree(bytes_key, ol)[1:3] == ("oversize", "objects")


UTF8_EDGES = {"surrogate": b"\xed\xa0\x80", "overlong": b"\xc0\x80", "beyond U+10FFFF": b"\xf4\x90\x80\x80",
               "cut short": b"\xe2\x82", "U+FFFF": b"\xef\xbf\xbf", "NUL": b"\x00"}


@needs_msgspec
@pytest.mark.parametrize("edge", sorted(UTF8_EDGES))
def test_msgspec_and_msgpack_read_utf8_alike(edge):
    """A string msgspec reads (a top-level key, an item of the over-long list) is one msgpack reads."""
    rm = SCHEMAS["RiskMap"]
    text = UTF8_EDGES[edge]
    raw_str = bytes([0xA0 | len(text)]) + text
    body = {k: v for k, v in WIRE["RiskMap"].items() if k != "coverage_missing"}
    head = msgpack.Packer().pack_map_header(len(body) + 3)
    rest = b"".join(pack(k) + pack(v) for k, v in body.items()) + pack("pad") + pack(b"\x00" * EARLY_MIN_BYTES)
    names = msgpack.Packer().pack_array_header(2050) + pack("rsu-1") * 2049
    valid = edge in ("U+FFFF", "NUL")
    as_item = head + rest + pack("x") + pack(1) + pack("coverage_missing") + names + raw_str
    as_key = head + rest + raw_str + pack(1) + pack("coverage_missing") + names + pack("rsu-1")
    for payload in (as_item, as_key):
        assert agree(payload, rm)[1] == ("oversize" if valid else "malformed")
        assert (early(payload, rm) is not None) == valid
