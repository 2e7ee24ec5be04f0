"""The compiled codec: msgspec encodes and decodes our messages, the wire unchanged.

Each message class (and list item class) is given, from its fields' specs, the msgspec
types that say the same: bounds as ``Meta(ge=..., le=...)`` (a float with no bounds
within the finite doubles, so NaN and inf fail as the checked path fails them), string,
bytes, list and map lengths as ``max_length``, an enum as a ``Literal``, map keys as
strings of at most 256 chars. msgspec then decodes a payload straight into the frozen
dataclass and checks it in C, and encodes the dataclasses (list items included) in C. A
list item that a receiver gets by the hundred (an ObjectList's detections) is a frozen
Struct made from its dataclass's specs (:func:`item_struct`), so that it comes out of the
strict decode as it is.

Decoding is a fast path only: :func:`decode` answers a message only when msgspec
accepted the payload, the checks msgspec cannot say (a bytes length that must be a
multiple, packed float32 that must be finite) hold, and the payload is canonical (the
bytes our encoder writes for that message: no key the class lacks, none twice, every
float a double), as every agent of ours sends. The receivers also let it take a payload
of the same keys in another layout (``any_layout``: another order, defaults left out,
float32, a key twice; what another sender, or a load generator, may write), once a
decode into Structs that refuse keys the class lacks has read every key, so that
nothing is skipped unread: for a receiver (a class to expect) that one decode is the
only one, the message converted from its Structs, and the items' Structs are kept a
moment for the cloud's columns (:func:`item_values`). Anything else answers ``None`` and
:mod:`common.messages` decodes the payload on its checked path, which names the reason.
So what is rejected, and with which reason tag, is the checked path's word alone: the
fast path never rejects, and accepts only what the checked path accepts (the tests
compare both on the fuzz corpus). Without msgspec installed, or with the environment
variable ``VRC_CODEC=checked`` (to compare the two, e.g. in ``vrc bench bus``),
:data:`AVAILABLE` is False and every call takes the checked path.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import weakref
from typing import Annotated, Any, Literal

import numpy as np

from common.config import MAX_KEY_LEN, SCALAR_KINDS, Spec, field_specs

try:
    import msgspec
    from msgspec import Meta
except ImportError:  # pragma: no cover - the dependency is declared; the checked path still works
    msgspec = None

AVAILABLE = msgspec is not None and os.environ.get("VRC_CODEC", "compiled") != "checked"
# what msgspec raises on a payload it does not take: its own errors, and RecursionError where it
# skips a value nested deeper than Python's recursion limit (msgpack allows 1024 levels)
_REFUSED = (msgspec.MsgspecError, RecursionError) if msgspec is not None else ()
_MAX_DOUBLE = 1.7976931348623157e308
_INT64_MAX = 2**63 - 1


def _number(base: type, spec: Spec, lo: float | None, hi: float | None) -> Any:
    meta: dict[str, Any] = {}
    if lo is not None:
        meta["gt" if spec.lo_open else "ge"] = base(lo)
    if hi is not None:
        meta["lt" if spec.hi_open else "le"] = base(hi)
    return Annotated[base, Meta(**meta)] if meta else base


def _sized(t: Any, max_len: int | None) -> Any:
    return Annotated[t, Meta(max_length=max_len)] if max_len is not None else t


def _type(spec: Spec, item: Any = None) -> Any:
    """The msgspec type that accepts what ``spec`` accepts (never more); a list's items as
    ``item(spec.item)`` when given (the strict Structs of :func:`_strict`)."""
    k = spec.kind
    key = Annotated[str, Meta(max_length=MAX_KEY_LEN)]
    if spec.choices:
        t: Any = Literal[tuple(spec.choices)]
    elif k == "float":  # unbounded: within the finite doubles, as the checked path wants it finite
        t = _number(float, spec, -_MAX_DOUBLE if spec.lo is None else spec.lo,
                    _MAX_DOUBLE if spec.hi is None else spec.hi)
    elif k == "int":
        t = _number(int, spec, spec.lo, spec.hi)
    elif k == "str":
        t = _sized(str, spec.max_len)
    elif k == "bool":
        t = bool
    elif k == "bytes":
        t = _sized(bytes, spec.max_len)
    elif k == "list" and spec.item is not None and _typed(spec.item):
        t = _sized(list[spec.item if item is None else item(spec.item)], spec.max_len)
    elif k == "list_str":
        t = _sized(list[key], spec.max_len)
    elif k == "map_int":
        t = _sized(dict[key, Annotated[int, Meta(ge=-_INT64_MAX, le=_INT64_MAX)]], spec.max_len)
    elif k == "map_float":
        t = _sized(dict[key, Annotated[float, Meta(ge=-_MAX_DOUBLE, le=_MAX_DOUBLE)]], spec.max_len)
    else:
        raise TypeError(f"no compiled type for a {k!r} field")  # that class keeps the checked path only
    return t | None if spec.optional else t


def item_struct(dc: type) -> type:
    """A list item class (a frozen dataclass of spec'd fields) as a frozen msgspec Struct
    of the same name, fields, defaults and methods, typed from the same specs (:func:`_type`)
    and refusing keys it lacks: a receiver's items come straight out of the one strict
    decode (:func:`_struct` takes the class as its own Struct), and the encoder writes them
    in C, where building frozen dataclasses from Structs costs twice the decode. The
    dataclass's fields stay the class's ``__dataclass_fields__``, so its specs are read
    where they always were (:func:`common.config.field_specs`) and ``dataclasses.fields``,
    ``replace`` and ``asdict`` take an item as they took the dataclass. Equal, hashable and
    immutable as the dataclass was (by its fields; an assignment raises AttributeError).
    Without msgspec: the dataclass itself."""
    if msgspec is None:  # pragma: no cover - the dependency is declared
        return dc
    specs = field_specs(dc)
    fields: list[tuple] = []
    for name, spec, required, default in specs:
        t = _type(spec, _struct)
        fields.append((name, t) if required else
                      (name, t, msgspec.field(default_factory=default) if callable(default) else default))
    namespace = {k: v for k, v in vars(dc).items()
                 if not (k.startswith("__") and k.endswith("__")) and k not in dc.__dataclass_fields__}
    namespace["__doc__"] = dc.__doc__
    st = msgspec.defstruct(dc.__name__, fields, module=dc.__module__, namespace=namespace, frozen=True, kw_only=True,
                           forbid_unknown_fields=True,
                           gc=not all(spec.kind in SCALAR_KINDS for _, spec, _, _ in specs))  # scalars: no cycles
    st.__qualname__ = dc.__qualname__
    st.__dataclass_fields__ = dc.__dataclass_fields__
    return st


def _is_struct(cls: type) -> bool:
    return msgspec is not None and isinstance(cls, msgspec.StructMeta)


@functools.cache
def _typed(cls: type) -> bool:
    """Give ``cls`` the annotations its specs make (msgspec reads a dataclass's
    annotations; the dataclass machinery is done with them): True if every field has one."""
    if _is_struct(cls):  # typed from its specs when it was made (item_struct)
        return True
    try:
        hints = {name: _type(spec) for name, spec, _, _ in field_specs(cls)}
    except TypeError:
        return False
    cls.__annotations__ = hints
    return True


@functools.cache
def _post_checks(cls: type) -> tuple[tuple[str, int, bool, type | None], ...]:
    """(field, multiple_of, f32, None) of the bytes fields of ``cls`` whose checks msgspec
    cannot say, and (field, 1, False, item class) of its lists whose items have some."""
    out = []
    for name, spec, _, _ in field_specs(cls):
        if spec.kind == "bytes" and (spec.multiple_of > 1 or spec.f32):
            out.append((name, spec.multiple_of, spec.f32, None))
        elif spec.kind == "list" and spec.item is not None and _post_checks(spec.item):
            out.append((name, 1, False, spec.item))
    return tuple(out)


def _holds(obj: Any, checks: tuple[tuple[str, int, bool, type | None], ...]) -> bool:
    """Whether the checks msgspec cannot say hold for ``obj`` (its list items included)."""
    for name, multiple, f32, item in checks:
        value = getattr(obj, name)
        if item is not None:
            inner = _post_checks(item)
            if not all(_holds(v, inner) for v in value):
                return False
        elif len(value) % multiple or (f32 and value and not np.isfinite(np.frombuffer(value, dtype="<f4")).all()):
            return False
    return True


@functools.cache
def _struct(cls: type) -> type:
    """A msgspec Struct with the fields of ``cls`` (and of its list items: Structs too) that
    refuses any key it lacks, where decoding into the dataclass skips such a key unread. An
    item class that is a Struct already (:func:`item_struct`: the same types, refusing keys
    it lacks) is its own."""
    if _is_struct(cls):
        return cls
    fields: list[tuple] = [("schema", str), ("v", int)] if hasattr(cls, "SCHEMA") else []
    for name, spec, required, default in field_specs(cls):
        t = _type(spec, _struct)
        fields.append((name, t) if required else
                      (name, t, msgspec.field(default_factory=default) if callable(default) else default))
    return msgspec.defstruct(f"{cls.__name__}Keys", fields, kw_only=True, forbid_unknown_fields=True, gc=False)


@functools.cache
def _strict(cls: type) -> Any:
    return msgspec.msgpack.Decoder(_struct(cls))


if AVAILABLE:
    class _Head(msgspec.Struct):
        schema: str
        v: int

    _head = msgspec.msgpack.Decoder(_Head)
    _raw_map = msgspec.msgpack.Decoder(dict[str, msgspec.Raw])


@functools.cache
def _decoder(cls: type) -> tuple[Any, tuple[tuple[str, int, bool, type | None], ...]] | None:
    if not AVAILABLE or not _typed(cls):
        return None
    return msgspec.msgpack.Decoder(cls), _post_checks(cls)


def decode(payload: bytes | bytearray | memoryview, cls: type | None, schemas: dict[str, type],
           any_layout: bool = False) -> Any:
    """The message in ``payload`` if it is valid for the compiled path (of class ``cls``,
    or the one its ``schema`` names when ``cls`` is None), else None: let the checked
    path decide (and name the defect). The payload must be canonical; with ``any_layout``
    it may be laid out otherwise (keys in another order, fields at their defaults left out,
    a float packed as float32 or an int), once a second decode into Structs that refuse
    unknown keys (:func:`_struct`) shows that every key, its list items' too, is a field."""
    if not AVAILABLE:
        return None
    if any_layout and cls is not None:
        receive = _receivers.get(cls)
        if receive is None:
            receive = _receiver_of(cls)
        if receive:
            return receive(payload, schemas)
    try:
        head = _head.decode(payload)
    except _REFUSED:
        return None
    known = schemas.get(head.schema)  # a schema the checked path knows, and the one expected
    if known is None or (cls is not None and known is not cls) or head.v != known.VERSION:
        return None
    cls = known
    dec = _decoder(cls)
    if dec is None:
        return None
    decoder, checks = dec
    try:
        msg = decoder.decode(payload)
    except _REFUSED:
        return None
    if not _holds(msg, checks):
        return None
    # canonical only: msgspec skips the keys a class does not have without reading them (a
    # key of bad UTF-8, a map of int keys inside), which the checked path refuses; a payload
    # that is what our encoder writes for the message has none, so both read it alike
    if _map_len(payload) == 2 + len(_names(cls)) and encode(msg) == payload:  # canonical: every key, in order
        return msg
    if not any_layout:
        return None
    try:
        _strict(cls).decode(payload)
    except _REFUSED:
        return None
    return msg


@functools.cache
def _via_structs(cls: type) -> bool:
    """Whether a receiver's payload of ``cls`` (any layout) is taken by one decode into the
    strict Structs and converted from them (:func:`_decode_via_structs`), rather than by a
    decode into the dataclass and then a second into the Structs to see every key (or, for a
    canonical payload, the message encoded again to compare): every class the compiled path
    takes (an ObjectList of 200 detections 0.19 -> 0.15 ms, a VehicleState 3.3 -> 2.1 us)."""
    return _decoder(cls) is not None


_RECENT_ITEMS = 16  # messages whose items' Structs are kept (the cloud asks at once, for its columns)
_recent_items: dict[int, tuple[Any, list]] = {}  # id(message) -> (a weak reference to it, its items' Structs)


def _decode_via_structs(payload: bytes | bytearray | memoryview, cls: type, schemas: dict[str, type]) -> Any:
    """:func:`decode` with ``any_layout`` for a class of :func:`_via_structs`, in one decode:
    into the Structs that refuse unknown keys (:func:`_struct`, the types of the dataclass's
    fields, so a payload they take is one the dataclass decode takes, every key read), the
    header checked as :func:`decode` checks it, and the message converted from them (the
    same values: the same types and bounds). The payloads it answers are those :func:`decode`
    answers the other way; their items' Structs are kept a moment for :func:`item_values`."""
    receive = _receivers.get(cls)
    if receive is None:
        receive = _receiver_of(cls)
    return receive(payload, schemas) if receive else None


_receivers: dict[type, Any] = {}  # class -> its receive function (_receiver), made at its first payload


def _receiver_of(cls: type) -> Any:
    """Make and keep the receive function of ``cls`` (False for a class the structs do not take)."""
    receive = _receivers[cls] = _receiver(cls) if _via_structs(cls) else False
    return receive


def _receiver(cls: type) -> Any:
    """:func:`_decode_via_structs` for ``cls``, with what it looks up bound once (a receiver
    runs it per message: every call and lookup on the way costs, and more so on a thread
    that has just woken)."""
    strict = _strict(cls).decode
    checks = _post_checks(cls)
    names = _direct(cls)
    version = cls.VERSION
    list_name = cls.ITEMS
    asdict = msgspec.structs.asdict
    set_dict = object.__setattr__  # past a frozen dataclass's __setattr__, as its __init__ goes
    error = _REFUSED
    new = cls.__new__
    recent = _recent_items
    ref = _ItemsRef

    def receive(payload: bytes | bytearray | memoryview, schemas: dict[str, type]) -> Any:
        try:
            s = strict(payload)
        except error:
            return None
        if schemas.get(s.schema) is not cls or s.v != version or (checks and not _holds(s, checks)):
            return None
        if names is not None:  # the Structs' values are the message's: its __dict__ as they are
            msg = new(cls)
            d = asdict(s)  # the Struct's fields in order: the header's two, then the message's
            del d["schema"], d["v"]
            set_dict(msg, "__dict__", d)
        else:
            try:
                msg = msgspec.convert(s, cls, from_attributes=True)
            except error:  # pragma: no cover - the same types and bounds as the decode's
                return None
        items = getattr(s, list_name) if list_name is not None else None
        if items:
            key = id(msg)
            try:
                if len(recent) >= _RECENT_ITEMS:
                    recent.pop(next(iter(recent)), None)
                gone = ref(msg, _drop_items)
                gone.key = key
                recent[key] = (gone, items)
            except (RuntimeError, StopIteration):  # pragma: no cover - another thread's decode at that instant
                pass
        return msg

    return receive


@functools.cache
def _direct(cls: type) -> tuple[str, ...] | None:
    """The field names of ``cls`` if a message of it is its strict Struct's values as they
    are (:func:`_decode_via_structs`): a dataclass without ``__post_init__`` whose list items
    are Structs themselves (:func:`item_struct`), so that nothing is left to convert (the
    values are of the field's types and bounds already, the Struct is let go). Filled in
    field order, as the dataclass's ``__init__`` fills it (without its cost: 12 assignments
    through ``object.__setattr__`` for a frozen one). Else None: ``msgspec.convert``."""
    if hasattr(cls, "__post_init__") or hasattr(cls, "__slots__") or not all(
            f.init for f in dataclasses.fields(cls)):
        return None
    for _, spec, _, _ in field_specs(cls):
        if spec.kind == "list" and (spec.item is None or not _is_struct(spec.item)):
            return None
    names = tuple(name for name, _, _, _ in field_specs(cls))
    return names if _struct(cls).__struct_fields__ == ("schema", "v") + names else None


class _ItemsRef(weakref.ref):
    """A weak reference to a message whose items' Structs are kept, with the key they are kept
    under (one callback for all, not a function made per message)."""

    __slots__ = ("key",)


def _drop_items(ref: _ItemsRef) -> None:
    """A message gone: its items' Structs with it (unless the id is another message's now)."""
    hit = _recent_items.get(ref.key)
    if hit is not None and hit[0] is ref:
        _recent_items.pop(ref.key, None)


def item_values(msg: Any, names: tuple[str, ...]) -> list[list] | None:
    """For a message this process decoded a moment ago on the compiled path (by
    :func:`decode` with ``any_layout``, a class of :func:`_via_structs`), the values of the
    fields ``names`` of its items, a list per name in the items' order, read from the
    Structs it was converted from (the same values, read faster than from the dataclasses);
    else None (read them from the message). A message is frozen and no receiver changes its
    list in place (the runner hands one message to its cores on that understanding)."""
    hit = _recent_items.get(id(msg))
    if hit is None or hit[0]() is not msg:
        return None
    items = hit[1]
    if len(items) != len(getattr(msg, type(msg).ITEMS)):  # pragma: no cover - a message is frozen
        return None
    fields = type(items[0]).__struct_fields__
    columns = list(zip(*map(msgspec.structs.astuple, items)))  # a pass in C per item: 26 us for 200, not 48
    return [list(columns[fields.index(name)]) for name in names]


@functools.cache
def _unlimited(spec: Spec) -> Any:
    """A decoder of a container field's own type without its length limit (None where the
    compiled path has no type for the field)."""
    try:
        return msgspec.msgpack.Decoder(_type(dataclasses.replace(spec, max_len=None, optional=False), _struct))
    except TypeError:
        return None


def entries(value: bytes | memoryview, spec: Spec) -> int | None:
    """How many items (or distinct keys) the msgpack list or map ``value`` holds, if msgspec
    reads it as the type of a field of ``spec`` without its length limit; else None. What it
    reads so is msgpack the checked decoder reads too (every map key a string of its type's
    names, every string valid UTF-8, nothing but the type's values), so an over-long one can
    be refused by its length without being built as Python objects (10,001 detections: 3.3
    ms here, where msgpack builds them in 13). Without the compiled codec: None."""
    if not AVAILABLE:
        return None
    decoder = _unlimited(spec)
    if decoder is None:
        return None
    try:
        return len(decoder.decode(value))
    except _REFUSED:
        return None


def raw_map(payload: bytes | bytearray | memoryview) -> dict[str, memoryview] | None:
    """The top-level map ``payload`` as its keys and their values as raw msgpack, unbuilt
    (msgspec skips each value: 0.7 ms for 1.5 MB here); None if msgspec reads no map of
    string keys there (a key given twice is read once: compare the map's header), and
    without the compiled codec."""
    if not AVAILABLE:
        return None
    try:
        return {key: memoryview(raw) for key, raw in _raw_map.decode(payload).items()}
    except _REFUSED:
        return None


def _map_len(payload: bytes | bytearray | memoryview) -> int:
    """How many keys the map ``payload`` starts with says it holds (a map of our encoder: a
    fixmap, map16 or map32 header)."""
    b = payload[0]
    if 0x80 <= b <= 0x8F:
        return b & 0x0F
    size = {0xDE: 2, 0xDF: 4}.get(b, 0)
    return int.from_bytes(payload[1:1 + size], "big") if size else -1


def _hook(value: Any) -> Any:
    """Numpy scalars become Python numbers (as the checked path's encoder does)."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__}")


if AVAILABLE:
    _encoder = msgspec.msgpack.Encoder(enc_hook=_hook)


@functools.cache
def _names(cls: type) -> tuple[str, ...] | None:
    """The wire keys of ``cls`` in order, if its list items encode in C as well."""
    if not AVAILABLE or not _typed(cls):
        return None
    return tuple(name for name, _, _, _ in field_specs(cls))


def encode(msg: Any) -> bytes | None:
    """``msg`` as msgpack, byte for byte what the checked path's encoder writes (header
    first, then the fields in order, list items as maps of their fields); None if the
    compiled path does not take its class."""
    enc = _encoders.get(type(msg))
    if enc is None:
        enc = _encoders[type(msg)] = _encoder_of(type(msg))
    return enc(msg) if enc else None


_encoders: dict[type, Any] = {}  # class -> its encode function (_encoder_of), made at its first message


def encoder(cls: type) -> Any:
    """The function :func:`encode` runs for a message of ``cls`` (the same bytes), or None if the
    compiled path does not take the class (then :func:`encode` answers None)."""
    enc = _encoders.get(cls)
    if enc is None:
        enc = _encoders[cls] = _encoder_of(cls)
    return enc or None


def _map_header(n: int) -> bytes:
    """The msgpack header of a map of ``n`` entries, in its shortest form (as msgspec writes it)."""
    if n < 16:
        return bytes([0x80 | n])
    return b"\xde" + n.to_bytes(2, "big") if n < 65536 else b"\xdf" + n.to_bytes(4, "big")


def _encoder_of(cls: type) -> Any:
    """The encode function of ``cls`` (False if the compiled path does not take it): msgspec
    writes a dataclass as the map of its fields in order, so the message is the header's
    two entries, written once, and then that map's entries (its own map header cut off and
    one of two entries more put first): the same bytes as the map of header and fields in
    one, without building that map per message (RiskMap 2.2 -> 1.3 us). msgspec leaves out
    a field the instance's ``__dict__`` lacks (one a decode into the dataclass left at its
    class default): a map of fewer entries than fields is written from the map of them all."""
    names = _names(cls)
    if names is None or any(name.startswith("_") for name in names):
        return False
    schema, version = cls.SCHEMA, cls.VERSION
    prefix = _map_header(len(names) + 2) + _encoder.encode({"schema": schema, "v": version})[1:]
    own = _map_header(len(names))
    skip = len(own)
    pack = _encoder.encode

    def encode(msg: Any) -> bytes:
        packed = pack(msg)
        if packed[:skip] == own:  # every field written, in order
            return prefix + memoryview(packed)[skip:]
        body = {"schema": schema, "v": version}
        for name in names:
            body[name] = getattr(msg, name)
        return pack(body)

    return encode
