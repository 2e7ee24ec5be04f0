"""A site built once and kept on disk, so that the agents of a run do not each build it.

Building the site (anchors, route lattices, static factors) takes about 80 ms on a
fast machine and a quarter of a second on a slow one, in every agent at start-up. A
built site is stored in the user's cache directory (``$XDG_CACHE_HOME/riskocc-vrc/sites``
or ``~/.cache/riskocc-vrc/sites``; ``VRC_CACHE_DIR`` names another directory, and
``VRC_CACHE_DIR=off`` turns the cache off) under a key made of:

* every site parameter (``repr`` of :class:`~common.sitemap.SiteParams`: floats exact),
* the source of the builder's modules (a change of the code is a new key),
* the Python and numpy versions (the file is a pickle).

Nothing is ever downloaded; a missing, unreadable or foreign file is built again and
written anew (atomically, so agents that start at once never read half a file). The
site read back is checked against its key and parameters before it is used.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
from pathlib import Path

import numpy as np

from common import errors, messages, sitemap
from common.sitemap import Site, SiteParams, build_site

FORMAT = 1
MAX_FILES = 32  # older entries are removed beyond this many
_SOURCES = (sitemap, messages, errors)  # build_site's code: what a cached site depends on


def user_cache_dir(kind: str) -> Path | None:
    """The project's cache directory for one kind of thing (``sites``, ``asn1``), or None when
    the cache is off: ``$VRC_CACHE_DIR/<kind>``, else ``$XDG_CACHE_HOME`` or ``~/.cache``
    under ``riskocc-vrc/<kind>``."""
    env = os.environ.get("VRC_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "no") else Path(env) / kind
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "riskocc-vrc" / kind


def cache_dir() -> Path | None:
    """The directory of cached sites, or None when the cache is off."""
    return user_cache_dir("sites")


def load_or_build(d: Path | None, name: str, key: str, build, valid, max_files: int = MAX_FILES):
    """``(value, from_cache)``: the value pickled as ``<d>/<name>.pickle`` when its stored key is
    ``key`` and ``valid(value)`` holds, else ``build()``, stored there (atomically) for next time.
    With ``d`` None (the cache off) it is always built."""
    if d is None:
        return build(), False
    path = d / f"{name}.pickle"
    try:
        with open(path, "rb") as fh:
            stored_key, value = pickle.load(fh)
        if stored_key == key and valid(value):
            return value, True
    except Exception:  # missing, truncated, written by other code: build it again
        pass
    value = build()
    _store(d, path, key, value, max_files)
    return value, False


def site_key(params: SiteParams) -> str:
    h = hashlib.sha256()
    h.update(f"{FORMAT}\n{sys.version}\n{np.__version__}\n{params!r}\n".encode())
    for mod in _SOURCES:
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:32]


def load_site(params: SiteParams) -> Site:
    """The site of ``params``: from the cache when it holds it, else built (and stored)."""
    d = cache_dir()
    if d is None:
        return build_site(params)
    try:
        key = site_key(params)
    except OSError:
        return build_site(params)
    site, _ = load_or_build(d, key, key, lambda: build_site(params),
                            lambda s: isinstance(s, Site) and s.params == params)
    return site


def _store(d: Path, path: Path, key: str, value, max_files: int) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        d.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            pickle.dump((key, value), fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
        entries = sorted(d.glob("*.pickle"), key=lambda p: p.stat().st_mtime)
        for old in entries[:-max_files]:
            old.unlink(missing_ok=True)
    except Exception:  # a read-only or full disk, a value that does not pickle: the cache is only an optimisation
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
