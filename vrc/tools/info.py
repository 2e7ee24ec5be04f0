"""``vrc info FILE``: what an MCAP recording holds, per topic and per vehicle.

Per topic: the schema, message count, rate [Hz], payload bytes, gaps in every
publisher's ``seq`` (what the recorder never got), and the stamp-to-log latency
(``log_time - stamp_ns``: how old a message was when the recorder stored it)
p50/p90/max [ms]. Per vehicle: its mode timeline from its VehicleState messages.
Per agent whose Health times its tick's stages: each stage's p50 (the median of its
Health's per-second p50s) and p99 (the worst second's) [ms].
The file's metadata records (the run's scenario, links, faults, seed, software
versions, the recorder's own seq-gap report) are shown as they are.

Times ``t_s`` are seconds from the scenario's ``t0`` when the file's ``run`` (or
``io``) metadata holds ``t0_ns``, else from the first message (or the earliest
VehicleState stamp, if that is earlier).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import numpy as np

from common import keys
from common.errors import ConfigError, DecodeError
from common.keys import id_from_key, schema_for_key
from common.messages import Health, VehicleState, decode
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from runtime.recording import SeqTracker, file_summary, read_decoded, read_metadata


def _pct(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, dtype=np.float64)
    return {"p50": round(percentile(a, 50), 3), "p90": round(percentile(a, 90), 3),
            "max": round(float(a.max()), 3)}


def _stage_summary(per_second: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, float]]:
    """Each stage's p50 over the run (the median of the per-second p50s) and p99 (the worst second's)."""
    return {name: {"p50_ms": round(float(np.median(q["p50"])), 3) if q.get("p50") else None,
                   "p99_ms": round(max(q["p99"]), 3) if q.get("p99") else None, "seconds": len(q.get("p50", []))}
            for name, q in per_second.items()}


def _t0_ns(meta: dict[str, dict[str, str]]) -> int | None:
    for rec in ("run", "io"):
        v = meta.get(rec, {}).get("t0_ns")
        if v is not None:
            try:
                return int(v)
            except ValueError:
                pass
    return None


def file_info(path: str | os.PathLike | list) -> dict[str, Any]:
    """Everything ``vrc info`` shows, as plain JSON-able data. A list of paths (the
    splits of a rotated recording, in order) is summarised as one recording."""
    paths = [os.fspath(p) for p in path] if isinstance(path, list | tuple) else [os.fspath(path)]
    if not paths:
        raise ConfigError("no file given")
    meta: dict[str, dict[str, str]] = {}
    fs = {"chunks": 0, "compression": [], "attachments": []}
    for p in paths:
        for name, rec in read_metadata(p).items():
            meta.setdefault(name, {}).update(rec)
        one = file_summary(p)
        fs["chunks"] += one["chunks"]
        fs["compression"] = sorted(set(fs["compression"]) | set(one["compression"]))
        fs["attachments"] += [a for a in one["attachments"] if a not in fs["attachments"]]
    topics: dict[str, dict[str, Any]] = {}
    latency: dict[str, list[float]] = {}
    seqs = SeqTracker()
    modes: dict[str, list[dict[str, Any]]] = {}
    last_mode: dict[str, str] = {}
    stages: dict[str, dict[str, dict[str, list[float]]]] = {}  # agent -> stage -> p50/p99 -> per Health
    first_ns = last_ns = None
    n = 0
    for m in (m for p in paths for m in read_decoded(p, headers_only=True)):  # every message, good or bad
        n += 1
        first_ns = m.log_time_ns if first_ns is None else first_ns
        last_ns = m.log_time_ns
        t = topics.get(m.topic)
        if t is None:
            t = topics[m.topic] = {"schema": m.schema_name, "count": 0, "bytes": 0, "first_ns": m.log_time_ns,
                                   "last_ns": m.log_time_ns}
            latency[m.topic] = []
        t["count"] += 1
        t["bytes"] += len(m.payload)
        t["last_ns"] = m.log_time_ns
        h = m.message
        if "seq" in h:
            seqs.observe(m.topic, h.get("source", ""), h["seq"])
        if h.get("stamp_ns"):
            latency[m.topic].append((m.log_time_ns - h["stamp_ns"]) / 1e6)
        cls = schema_for_key(m.topic)
        if cls is VehicleState and "mode" in h:
            vid = id_from_key(m.topic)
            if last_mode.get(vid) != h["mode"]:
                last_mode[vid] = h["mode"]
                modes.setdefault(vid, []).append({"stamp_ns": h.get("stamp_ns", m.log_time_ns), "mode": h["mode"]})
        elif cls is Health:
            try:
                stage_ms = decode(m.payload, expect=Health).stage_ms
            except DecodeError:
                stage_ms = {}
            if stage_ms:
                k = keys.parse(m.topic)
                per = stages.setdefault(f"{k.role}/{k.id}", {})
                for name, v in stage_ms.items():
                    stage, _, q = name.rpartition(":")
                    per.setdefault(stage, {}).setdefault(q, []).append(v)
    t0 = _t0_ns(meta)
    stamps = [e["stamp_ns"] for tl in modes.values() for e in tl]
    origin = t0 if t0 is not None else min([first_ns or 0, *stamps])
    for topic, t in topics.items():
        span = (t["last_ns"] - t["first_ns"]) / 1e9
        t["rate_hz"] = round((t["count"] - 1) / span, 3) if span > 0 and t["count"] > 1 else None
        t["latency_ms"] = _pct(latency[topic])
        st = seqs.stats.get(topic)
        t["seq"] = {k: st[k] for k in ("publishers", "missing", "gaps", "out_of_order", "restarts", "gap_ranges")} \
            if st else None
    for timeline in modes.values():
        for entry in timeline:
            entry["t_s"] = round((entry["stamp_ns"] - origin) / 1e9, 3)
    sites: dict[str, dict[str, Any]] = {}  # a corridor's recording holds several: its traffic per site
    span_s = (last_ns - first_ns) / 1e9 if n else 0.0
    for topic, t in topics.items():
        k = keys.parse(topic)
        if k is not None:
            s = sites.setdefault(k.site, {"topics": 0, "messages": 0, "bytes": 0})
            s["topics"] += 1
            s["messages"] += t["count"]
            s["bytes"] += t["bytes"]
    for s in sites.values():
        s["bytes_per_s"] = round(s["bytes"] / span_s) if span_s > 0 else None
    return {
        "path": paths[0] if len(paths) == 1 else paths,
        "file_bytes": sum(os.path.getsize(p) for p in paths),
        "messages": n,
        "start_ns": first_ns,
        "end_ns": last_ns,
        "duration_s": round((last_ns - first_ns) / 1e9, 3) if n else 0.0,
        "t0_ns": t0,
        "chunks": fs["chunks"],
        "compression": fs["compression"],
        "attachments": fs["attachments"],
        "topics": dict(sorted(topics.items())),
        "sites": dict(sorted(sites.items())),
        "seq_missing": seqs.missing_total(),
        "modes": modes,
        "stages_ms": {agent: _stage_summary(per) for agent, per in sorted(stages.items())},
        "metadata": meta,
    }


def render_table(info: dict[str, Any]) -> str:
    """The readable report."""
    where = info["path"] if isinstance(info["path"], str) else f"{len(info['path'])} files ({info['path'][0]} ...)"
    lines = [f"file: {where}  {info['file_bytes'] / 1e6:.2f} MB  {info['messages']} messages  "
             f"{info['duration_s']:.2f} s  {info['chunks']} chunks ({', '.join(info['compression']) or '-'})"]
    if info["attachments"]:
        lines.append(f"attachments: {', '.join(info['attachments'])}")
    head = f"{'topic':<34}{'schema':<13}{'count':>7}{'rate Hz':>9}{'missing':>9}{'p50 ms':>9}{'p90 ms':>9}" \
           f"{'max ms':>9}{'kB':>9}"
    lines += ["", head, "-" * len(head)]
    for topic, t in info["topics"].items():
        lat = t["latency_ms"]
        missing = "-" if t["seq"] is None else str(t["seq"]["missing"])
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.2f}"
        ms = [f"{lat[k]:.1f}" if k in lat else "-" for k in ("p50", "p90", "max")]
        lines.append(f"{topic:<34}{t['schema'] or '-':<13}{t['count']:>7}{rate:>9}{missing:>9}"
                     f"{ms[0]:>9}{ms[1]:>9}{ms[2]:>9}{t['bytes'] / 1e3:>9.1f}")
    gaps = [(topic, t["seq"]) for topic, t in info["topics"].items() if t["seq"] and t["seq"]["missing"]]
    if len(info.get("sites", {})) > 1:
        lines += ["", "per site: " + "; ".join(
            f"{site} {s['topics']} topics, {s['messages']} messages, {s['bytes'] / 1e3:.1f} kB"
            + (f" ({s['bytes_per_s'] / 1e3:.1f} kB/s)" if s["bytes_per_s"] is not None else "")
            for site, s in info["sites"].items())]
    lines.append("")
    lines.append(f"seq gaps: {info['seq_missing']} messages never recorded" if gaps else "seq gaps: none")
    for topic, st in gaps:
        ranges = ", ".join(f"{src} {a}-{b}" if a != b else f"{src} {a}" for src, a, b in st["gap_ranges"][:8])
        lines.append(f"  {topic}: {st['missing']} missing in {st['gaps']} gaps ({ranges})")
    origin = "t0" if info["t0_ns"] is not None else "the first message"
    for vid, timeline in info["modes"].items():
        tl = ", ".join(f"{e['t_s']:.2f}s {e['mode']}" for e in timeline)
        lines.append(f"{vid} modes (from {origin}): {tl}")
    for agent, per in info.get("stages_ms", {}).items():
        cells = ", ".join(f"{name} {_ms(st['p50_ms'])} / {_ms(st['p99_ms'])}" for name, st in per.items())
        lines.append(f"{agent} stages, ms p50 / p99: {cells}")
    for name, rec in info["metadata"].items():
        if name == "seq_gaps":
            continue
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in rec.items()))
    return "\n".join(lines)


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _print(text: str) -> None:
    try:
        print(text)
    except BrokenPipeError:  # piped into head: not an error
        sys.stderr.close()


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc info", description="Summarise an MCAP recording: per topic count, rate, seq gaps, "
                  "stamp-to-log latency and size; the vehicles' mode timeline; the file's metadata.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("file", nargs="+", help="the MCAP file (or the splits of one rotated recording, in order)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = p.parse_args(argv)

    def body() -> int:
        info = file_info(args.file if len(args.file) > 1 else args.file[0])
        _print(json.dumps(info, indent=2) if args.json else render_table(info))
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
