"""``vrc replay IO_LOG --verify cloud``: any recorded run as a regression test of the cloud.

The cloud agent's I/O log (``--log-io``) holds every input as its core got it (after
the receive-side link, with the runner's ``now``), every presence event, and every
RiskMap and PlannedPath it published. This rebuilds the core the same way the
cloud agent did (the attached scenario, or ``--scenario``; the logged ``--id``,
``--site``, ``--cycle``, ``t0``), feeds it exactly those inputs in virtual time, in
the order they were logged, calls ``tick`` at each logged cycle time, and compares
what comes out with what was published: every field but the per-send header
(``source``, ``seq``, ``sent_ns``). The first divergence is reported with its frame,
its key and the anchor (RiskMap ``risk``/``eta``) or point (PlannedPath
``points``/``speed_limit_mps``) where the values first differ.

Exit status 0 when every frame is identical, 1 at a divergence, 2 for bad input.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cloud_agent.core import CloudConfig, CloudCore
from common import keys
from common.errors import ConfigError
from common.messages import Health, Message, PlannedPath, RiskMap
from common.scenario import Scenario, load_scenario
from runtime.iolog import split_topic
from runtime.recording import DecodedMessage, read_attachments, read_decoded, read_metadata

HEADER_FIELDS = ("source", "seq", "sent_ns")


@dataclass
class Divergence:
    frame: int  # index of the cloud cycle (0 = the first logged one)
    t_s: float  # scenario time of that cycle
    key: str
    field: str
    detail: str
    index: int | None = None  # anchor (RiskMap) or point (PlannedPath)
    recorded: Any = None
    replayed: Any = None

    def describe(self) -> str:
        kind = " anchor " if keys.schema_for_key(self.key) is RiskMap else " point "
        where = "" if self.index is None else kind + str(self.index)
        return (f"frame {self.frame} (t={self.t_s:.3f}s) {self.key} {self.field}{where}: {self.detail}"
                f" (recorded {self.recorded}, replayed {self.replayed})")


@dataclass
class VerifyResult:
    frames: int = 0
    risk_maps: int = 0
    paths: int = 0
    inputs: int = 0
    rejected_inputs: int = 0
    presence_events: int = 0
    divergence: Divergence | None = None
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def identical(self) -> bool:
        return self.divergence is None and self.frames > 0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["identical"] = self.identical
        d["divergence_text"] = self.divergence.describe() if self.divergence else None
        return d


def _compare_bytes(name: str, rec: bytes, rep: bytes, dtype: str,
                   width: int) -> tuple[int | None, Any, Any, str] | None:
    a = np.frombuffer(rec, dtype=dtype)
    b = np.frombuffer(rep, dtype=dtype)
    if width > 1:
        a = a.reshape(-1, width)
        b = b.reshape(-1, width)
    n = min(len(a), len(b))
    diff = np.nonzero((a[:n] != b[:n]).reshape(n, -1).any(axis=1))[0]
    sizes = "" if len(a) == len(b) else f"; {len(a)} recorded against {len(b)} replayed entries"
    if len(diff) == 0:
        if len(a) == len(b):
            return None
        i = n  # equal up to the shorter one's end
        return i, a[i].tolist() if i < len(a) else None, b[i].tolist() if i < len(b) else None, sizes[2:]
    i = int(diff[0])
    return i, a[i].tolist(), b[i].tolist(), f"{len(diff)} of {n} differ, the first at {i}{sizes}"


_PACKED = {(RiskMap, "risk"): ("u1", 1), (RiskMap, "eta"): ("u1", 1), (PlannedPath, "points"): ("<f4", 2),
           (PlannedPath, "speed_limit_mps"): ("<f4", 1)}


def compare(recorded: Message, replayed: Message) -> tuple[str, tuple[int | None, Any, Any, str]] | None:
    """The first field where two messages differ (header fields excluded), or None."""
    if type(recorded) is not type(replayed):
        return "schema", (None, recorded.SCHEMA, replayed.SCHEMA, "another message type")
    for fl in dataclasses.fields(recorded):
        if fl.name in HEADER_FIELDS:
            continue
        a, b = getattr(recorded, fl.name), getattr(replayed, fl.name)
        packed = _PACKED.get((type(recorded), fl.name))
        if packed is not None:
            d = _compare_bytes(fl.name, a, b, *packed)
            if d is not None:
                return fl.name, d
        elif a != b:
            return fl.name, (None, a, b, "differs")
    return None


def _events(path: str) -> Iterator[tuple[str, str, DecodedMessage, int]]:
    """(direction, key, the logged message decoded as its key's type, the runner's now) in
    the order the runner logged them."""
    for m in read_decoded(path, log_time_order=False):
        direction, key = split_topic(m.topic)
        yield direction, key, m, m.log_time_ns


def build_core(path: str, scenario: str | None = None) -> tuple[CloudCore, dict]:
    """The cloud core as the logged agent built it, and the log's ``io`` metadata."""
    meta = read_metadata(path).get("io")
    if meta is None:
        raise ConfigError(f"{path} is not an agent's I/O log (no 'io' metadata record; run the agent with --log-io)")
    if meta.get("role") != "cloud":
        raise ConfigError(f"{path} is the I/O log of a {meta.get('role')!r} agent, not of the cloud")
    try:
        args = json.loads(meta.get("args", "{}"))
        t0_ns = int(meta["t0_ns"])
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"{path}: the 'io' metadata record is incomplete ({exc})") from exc
    sc = _scenario(path, scenario)
    site = args.get("site")
    if site:
        sc.site_params = dataclasses.replace(sc.site_params, site_id=keys.check_id(site, "--site"))
        sc._site = None
    cfg = CloudConfig.from_dict(sc.cloud)
    if args.get("cycle"):
        cfg = dataclasses.replace(cfg, cycle=args["cycle"])
    return CloudCore(sc, meta.get("id", "cloud"), cfg, t0_ns=t0_ns), meta


def _scenario(path: str, override: str | None) -> Scenario:
    if override:
        return load_scenario(override)
    data = read_attachments(path).get("scenario.toml")
    if data is None:
        raise ConfigError(f"{path} has no scenario.toml attachment: give --scenario")
    with tempfile.TemporaryDirectory() as tmp:
        p = os.path.join(tmp, "scenario.toml")
        with open(p, "wb") as fh:
            fh.write(data)
        return load_scenario(p)


def verify_cloud(path: str | os.PathLike, scenario: str | None = None, core: CloudCore | None = None) -> VerifyResult:
    """Replay the cloud's logged inputs into a fresh core (or ``core``) and compare its outputs."""
    path = os.fspath(path)
    built, meta = build_core(path, scenario)
    core = core or built
    t0_ns = int(meta["t0_ns"])
    res = VerifyResult()
    pending_out: list[tuple[str, DecodedMessage]] = []
    tick_ns: int | None = None

    def settle() -> bool:
        """Compare the recorded outputs of the cycle at ``tick_ns`` with the core's; False on a divergence."""
        nonlocal pending_out, tick_ns
        if tick_ns is None:
            return True
        produced = core.tick(tick_ns)
        recorded = [(k, p) for k, p in pending_out]
        frame, t_s = res.frames, (tick_ns - t0_ns) / 1e9
        res.frames += 1
        pending_out, tick_ns = [], None
        if [k for k, _ in produced] != [k for k, _ in recorded]:
            res.divergence = Divergence(frame, t_s, "(cycle)", "keys", "the cycle published other keys",
                                        recorded=[k for k, _ in recorded], replayed=[k for k, _ in produced])
            return False
        for (key, msg), (_, logged) in zip(produced, recorded, strict=True):  # the same keys, checked above
            if logged.error is not None:
                raise logged.error  # the cloud published it, so it decodes: the log is damaged
            rec_msg = logged.message
            res.risk_maps += isinstance(rec_msg, RiskMap)
            res.paths += isinstance(rec_msg, PlannedPath)
            d = compare(rec_msg, msg)
            if d is not None:
                name, (index, a, b, detail) = d
                res.divergence = Divergence(frame, t_s, key, name, detail, index, a, b)
                return False
        return True

    for direction, key, logged, now in _events(path):
        res.counts[direction] = res.counts.get(direction, 0) + 1
        if direction == "out":
            if keys.schema_for_key(key) is Health:
                continue  # the runner's, not the core's
            if tick_ns is not None and now != tick_ns and not settle():
                return res
            tick_ns = now
            pending_out.append((key, logged))
            continue
        if tick_ns is not None and not settle():  # an input after a cycle: that cycle is complete
            return res
        if direction in ("alive", "gone"):
            res.presence_events += 1
            core.on_alive(key, direction == "alive", now)
        elif direction == "in":
            res.inputs += 1
            if logged.message is None:
                res.rejected_inputs += 1
                continue
            core.on_message(key, logged.message, now)
    settle()
    return res


def main_verify(args) -> int:
    """Called by ``vrc replay --verify cloud``."""
    res = verify_cloud(args.file, args.scenario)
    if args.json:
        print(json.dumps(res.to_dict(), indent=2, default=str))
    else:
        print(f"verify cloud: {res.frames} cycles, {res.risk_maps} RiskMaps and {res.paths} PlannedPaths compared; "
              f"{res.inputs} inputs ({res.rejected_inputs} rejected), {res.presence_events} presence events replayed")
        if res.divergence is not None:
            print(f"DIVERGED at {res.divergence.describe()}")
        elif res.frames == 0:
            print("nothing to compare: the log holds no cloud cycle")
        else:
            print("identical: every RiskMap and PlannedPath replayed exactly")
    return 0 if res.identical else 1
