"""The ETSI ASN.1 modules compiled with asn1tools (UPER), once per machine.

Parsing the Common Data Dictionary (282 kB of ASN.1) takes most of a second; the
compiled specification is therefore kept in the user's cache directory
(``$XDG_CACHE_HOME/riskocc-vrc/asn1`` or ``~/.cache/riskocc-vrc/asn1``; ``VRC_CACHE_DIR``
names another directory and ``VRC_CACHE_DIR=off`` turns the cache off, as for the
site cache) under a key made of the ASN.1 files' bytes, the asn1tools version and the
Python version. A missing, unreadable or foreign file is compiled again and written
anew, atomically. Nothing is downloaded.

Two sets, compiled separately (the two generations of the dictionary define many of
the same names, and one flat namespace would lose them):

* ``cpm``: TS 103 324 Release 2 with the Release 2 dictionary (``ETSI-ITS-CDD``);
  ``cpm-asn1c``: the same with ``cpmContainers`` encoded without its extension bit, as
  asn1c-generated stacks do (see ``asn1/NOTICE``);
* ``cam``: EN 302 637-2 V1.4.1 with the Release 1 dictionary (``ITS-Container``).
"""

from __future__ import annotations

import hashlib
import sys
import threading
import time
from pathlib import Path

from common.sitecache import load_or_build, user_cache_dir

ASN1_DIR = Path(__file__).resolve().parent / "asn1"
_CPM_COMMON = ["cpm/CPM-OriginatingStationContainers.asn", "cpm/CPM-SensorInformationContainer.asn",
               "cpm/CPM-PerceptionRegionContainer.asn", "cpm/CPM-PerceivedObjectContainer.asn"]
# every set is an explicit list: a patched file defines the same module as the original
SETS: dict[str, list[str]] = {
    "cpm": ["cpm/ETSI-ITS-CDD.patched.asn", "cpm/CPM-PDU-Descriptions.asn", *_CPM_COMMON],
    "cpm-asn1c": ["cpm/ETSI-ITS-CDD.patched.asn", "cpm/CPM-PDU-Descriptions.asn1c-compat.patched.asn", *_CPM_COMMON],
    "cam": ["cam/ITS-Container.asn", "cam/CAM-PDU-Descriptions.asn"],
}
FORMAT = 1
MAX_FILES = 16

_lock = threading.Lock()
_compiled: dict[str, object] = {}
timings: dict[str, dict] = {}  # set -> {"source": "compiled"|"cache", "seconds": ...}: what the first use cost


def files(name: str) -> list[Path]:
    return [ASN1_DIR / rel for rel in SETS[name]]


def cache_dir() -> Path | None:
    """The directory of compiled specifications, or None when the cache is off."""
    return user_cache_dir("asn1")


def spec_key(name: str) -> str:
    import asn1tools

    h = hashlib.sha256(f"{FORMAT}\n{name}\n{sys.version}\n{asn1tools.__version__}\n".encode())
    for p in files(name):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:32]


def compile_set(name: str):
    """Compile one set from the vendored files (no cache)."""
    import asn1tools

    return asn1tools.compile_files([str(p) for p in files(name)], "uper")


def spec(name: str):
    """The compiled asn1tools specification of a set: from memory, else the cache, else compiled."""
    hit = _compiled.get(name)
    if hit is not None:
        return hit
    with _lock:
        hit = _compiled.get(name)
        if hit is None:
            t = time.perf_counter()
            hit, source = _load_or_compile(name)
            timings[name] = {"source": source, "seconds": round(time.perf_counter() - t, 4)}
            _compiled[name] = hit
    return hit


def _load_or_compile(name: str):
    if name not in SETS:
        raise KeyError(f"no ASN.1 set {name!r} (have: {', '.join(SETS)})")
    d = cache_dir()
    if d is None:
        return compile_set(name), "compiled"
    key = spec_key(name)
    compiled, hit = load_or_build(d, f"{name}-{key}", key, lambda: compile_set(name),
                                  lambda c: hasattr(c, "encode") and hasattr(c, "decode"), MAX_FILES)
    return compiled, "cache" if hit else "compiled"
