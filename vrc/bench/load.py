"""``vrc bench load``: one cloud agent under a site's worth of traffic, over real zenoh.

A router and a cloud agent run as their own processes; this process plays ``--rsus``
roadside units (``--objects`` detections each) and ``--icvs`` vehicles (a
VehicleState each tick, an Intention every second, so the cloud plans a path for
every one), all at ``--rate-hz``, for ``--warmup`` and then ``--duration`` seconds. It reads what the cloud
says about itself:

* the RiskMap rate and, per frame, the cycle time (``cycle_start_ns`` to the last
  path's ``sent_ns``) and the input age (``cycle_start_ns`` minus each input's stamp);
* every queue drop and rejection from the cloud's Health (inbox overflow, link queue,
  rate limit, ...), and how many of the messages sent here the cloud received;
* where the time goes: the same inputs through the agent's own runner and CloudCore in
  virtual time on an in-process bus, each part of a cycle timed: receiving (decode and
  checks), the core's stages as it times them itself (fusion: to the site frame and
  predicted, association, ego removal; risk; planning) and publishing.

Figures are printed and written as JSON (``--out``). The load generator shares the
machine with the cloud: on 2 cores, say so when quoting the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack

from common import keys
from common.errors import BusError, VrcError
from common.geo import LocalFrame
from common.messages import DetectedObject, Health, Intention, VehicleState, decode
from common.scenario import IcvSpec, load_scenario
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from runtime.bus import ZenohBus, client_config
from runtime.lifeline import child_env
from runtime.net import free_port
from vrc.bench import calibration


def _cpu_s(pid: int) -> float | None:
    """CPU seconds (user and system, all threads) a process has taken so far, from /proc; None
    where there is none (not Linux, or the process gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds each kind of thread of a process has taken so far (by thread name, its
    digits dropped: zenoh's runtime threads, the interpreter's main thread, ...), from /proc."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            raw = (task / "stat").read_text()
        except OSError:
            continue
        name = "".join(c for c in raw[raw.index("(") + 1:raw.rindex(")")] if not c.isdigit()).strip("-_ ") or "?"
        fields = raw.rsplit(")", 1)[1].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def _ms(xs: list[float], q: float) -> float | None:
    """A percentile for the JSON: rounded to the microsecond, None (null) for no values."""
    return round(percentile(xs, q), 3) if xs else None


class Load:
    """Pre-built traffic of one site: detections on the arms, vehicles on their approaches."""

    def __init__(self, sc, n_rsus: int, n_objects: int, n_icvs: int, seed: int = 1):
        rng = random.Random(seed)
        self.sc = sc
        self.site = sc.site_id
        self.frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
        anchors = sc.site.anchors
        self.rsu_ids = [f"load-rsu-{i}" for i in range(n_rsus)]
        self.objects: dict[str, list[dict]] = {}
        for rid in self.rsu_ids:
            idx = rng.sample(range(len(anchors)), n_objects)
            xy = anchors[idx]
            lat, lon = self.frame.to_wgs84(xy[:, 0], xy[:, 1])
            objs = []
            for j in range(n_objects):
                cls = rng.choice(["car", "car", "pedestrian", "cyclist", "truck"])
                objs.append(msgpack.unpackb(msgpack.packb(dataclasses.asdict(DetectedObject(
                    obj_id=j, cls=cls, lat_deg=float(lat[j]), lon_deg=float(lon[j]),
                    heading_deg=rng.uniform(0, 359), speed_mps=rng.uniform(0, 1.5 if cls == "pedestrian" else 8.0),
                    length_m=4.5 if cls in ("car", "truck") else 0.6, width_m=1.8 if cls in ("car", "truck") else 0.6,
                )))))
            self.objects[rid] = objs
        self.icvs = []
        approaches, n = ("N", "E", "S", "W"), sc.site_params.lanes_per_approach
        for i in range(n_icvs):
            a = approaches[i % 4]
            m = ("left", "straight", "right")[(i // 4) % 3]
            lane = 0 if m == "right" else n - 1 if m == "left" else (i // 12) % n
            spec = IcvSpec(id=f"load-icv-{i}", approach=a, maneuver=m, lane=lane,
                           start_distance_m=8.0 + 9.0 * ((i // 12) % 6), speed_mps=0.0, cruise_speed_mps=8.0)
            x, y, yaw = sc.icv_start(spec)
            lat, lon = self.frame.to_wgs84(x, y)
            heading = (90.0 - math.degrees(yaw)) % 360.0
            self.icvs.append((spec, float(lat), float(lon), heading))

    def rsu_payload(self, rid: str, seq: int, now_ns: int) -> bytes:
        return msgpack.packb({"schema": "ObjectList", "v": 1, "objects": self.objects[rid], "source": rid,
                              "seq": seq, "stamp_ns": now_ns, "sent_ns": now_ns}, use_bin_type=True)

    def state(self, i: int, seq: int, now_ns: int) -> VehicleState:
        spec, lat, lon, heading = self.icvs[i]
        return VehicleState(lat_deg=lat, lon_deg=lon, heading_deg=heading, speed_mps=0.0, source=spec.id, seq=seq,
                            stamp_ns=now_ns, sent_ns=now_ns)

    def intent(self, i: int, seq: int, now_ns: int) -> Intention:
        spec = self.icvs[i][0]
        return Intention(approach=spec.approach, maneuver=spec.maneuver, cruise_speed_mps=8.0, source=spec.id,
                         seq=seq, stamp_ns=now_ns, sent_ns=now_ns)


STAGES = ("to_site_frame", "associate", "remove_egos", "risk", "plan_all")  # CloudCore.tick's, in order


def where_time_goes(load: Load, ticks: int = 5) -> dict:
    """The same inputs through a real runner and CloudCore in virtual time, on an in-process bus; each
    part of a cycle timed [ms, p50 over ``ticks`` cycles]: ``receive`` (decode, limits and the core's
    on_message for one cycle's inputs), the core's own stages (its StageTimes), ``publish`` (what the
    runner's tick adds to the core's: encoding and publishing the RiskMap and the paths) and
    ``tick_total`` (the runner's whole tick step)."""
    from cloud_agent import kernels
    from cloud_agent.core import CloudConfig, CloudCore
    from common.clock import VirtualClock
    from runtime.bus import VirtualBus
    from runtime.runner import AgentRunner

    sc = load.sc
    period_ns = 100_000_000
    kernels.load()  # as the cloud agent runs once its compiled kernels are in (VRC_JIT=0: numpy)
    core = CloudCore(sc, cfg=CloudConfig.from_dict(sc.cloud))  # no t0: it ticks from the first step on
    core.stages.timer = time.perf_counter
    clock = VirtualClock(1_000_000_000_000)
    bus = VirtualBus()
    runner = AgentRunner(core, bus, clock)
    runner.start()
    runner.step()  # the first tick, on no inputs: the next falls due one period later
    t_first = clock.now_ns()
    parts: dict[str, list[float]] = {k: [] for k in ("receive", *STAGES, "publish", "tick_total")}
    for k in range(ticks):
        tick_ns = t_first + (k + 1) * period_ns
        now = tick_ns - 20_000_000  # the inputs come in 20 ms before the tick that uses them
        clock.advance_to(now)
        for rid in load.rsu_ids:
            bus.publish(keys.rsu_objects(load.site, rid), load.rsu_payload(rid, k, now))
        for i, (spec, *_rest) in enumerate(load.icvs):
            bus.publish(keys.veh_state(load.site, spec.id), load.state(i, k, now).encode())
            if k == 0:
                bus.publish(keys.veh_intent(load.site, spec.id), load.intent(i, 0, now).encode())
        t = time.perf_counter()
        runner.step()  # delivers: no tick falls due yet
        t1 = time.perf_counter()
        clock.advance_to(tick_ns)
        runner.step()  # the tick, and its outputs published
        t2 = time.perf_counter()
        stage_ms = {name: ms[-1] for name, ms in core.stages.last_second_ms().items()}
        parts["receive"].append((t1 - t) * 1e3)
        for name in STAGES:
            parts[name].append(stage_ms[name])
        parts["publish"].append((t2 - t1) * 1e3 - sum(stage_ms.values()))
        parts["tick_total"].append((t2 - t1) * 1e3)
    runner.stop()
    if runner.rejected or runner.inbox.overflow:
        raise VrcError(f"the in-process cloud refused inputs: {dict(runner.rejected)}")
    return {"detections": sum(len(m.objects) for m in core.rsu.values()), "vehicles": len(core.states),
            "egos_removed_per_tick": core.counters["egos_removed"] / ticks, "paths": core.counters["plans"],
            **{f"{k}_ms_p50": _ms(v, 50) for k, v in parts.items()}}


def run(args, folder: Path) -> dict:
    sc = load_scenario(args.scenario)
    load = Load(sc, args.rsus, args.objects, args.icvs)
    site = sc.site_id
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = child_env(dict(os.environ, PYTHONUNBUFFERED="1"))
    procs: list[subprocess.Popen] = []
    logs = []

    def start(name: str, *argv: str) -> subprocess.Popen:
        fh = open(folder / f"{name}.log", "wb")
        logs.append(fh)
        p = subprocess.Popen([sys.executable, "-m", "vrc.cli", *argv], stdout=fh, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        procs.append(p)
        return p

    frames: list[dict] = []
    paths_sent: dict[int, int] = {}  # cycle_start_ns -> latest path sent_ns
    health: list[Health] = []
    lock = threading.Lock()
    alive: dict[str, bool] = {}

    def on_risk(_k, payload):
        d = msgpack.unpackb(payload)
        with lock:
            frames.append({"cycle_start_ns": d["cycle_start_ns"], "sent_ns": d["sent_ns"],
                           "stamps": d["input_stamps"]})

    def on_path(_k, payload):
        d = msgpack.unpackb(payload)
        with lock:
            c = d["cycle_start_ns"]
            paths_sent[c] = max(paths_sent.get(c, 0), d["sent_ns"])

    def on_health(_k, payload):
        with lock:
            health.append(decode(payload, expect=Health))

    try:
        ready = folder / "router.ready"
        start("router", "router", "--listen", ep, "--ready-file", str(ready))
        deadline = time.monotonic() + 30
        while not ready.exists():
            if time.monotonic() > deadline:
                raise BusError("the router did not start")
            time.sleep(0.05)
        summ = folder / "cloud.json"
        with ZenohBus(client_config([ep])) as bus:
            bus.watch_alive(keys.all_alive(site), lambda k, a: alive.__setitem__(k, a))
            bus.subscribe(keys.cloud_risk(site), on_risk)
            bus.subscribe(keys.all_veh_paths(site), on_path)
            bus.subscribe(keys.health(site, "cloud", "cloud"), on_health)
            cloud = start("cloud", "cloud", "--connect", ep, "--summary", str(summ), "--cycle", args.cycle)
            deadline = time.monotonic() + 60
            while not alive.get(keys.alive(site, "cloud", "cloud")):
                if time.monotonic() > deadline or cloud.poll() is not None:
                    raise BusError("the cloud agent did not come up (see its log)")
                time.sleep(0.05)
            period = 1.0 / args.rate_hz
            sent = {"objects": 0, "state": 0, "intent": 0}
            gen_ms: list[float] = []
            t0 = time.monotonic()
            start_ns = time.time_ns() + int(args.warmup * 1e9)  # the window: after the warm-up
            k = 0
            cpu0: dict[str, float | None] | None = None  # CPU seconds of each process as the window opens
            threads0: dict[str, float] = {}  # and of each kind of the cloud's threads
            pids = {"cloud": cloud.pid, "router": procs[0].pid, "generator": os.getpid()}
            while time.monotonic() - t0 < args.warmup + args.duration:
                if cpu0 is None and time.time_ns() >= start_ns:
                    cpu0 = {name: _cpu_s(pid) for name, pid in pids.items()}
                    threads0 = _thread_cpu_s(cloud.pid)
                t_tick = t0 + k * period
                delay = t_tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                g = time.perf_counter()
                now = time.time_ns()
                for rid in load.rsu_ids:
                    bus.publish(keys.rsu_objects(site, rid), load.rsu_payload(rid, k, now))
                    sent["objects"] += 1
                for i, (spec, *_rest) in enumerate(load.icvs):
                    bus.publish(keys.veh_state(site, spec.id), load.state(i, k, now).encode())
                    sent["state"] += 1
                    if k % int(args.rate_hz) == 0:
                        intent = load.intent(i, k // int(args.rate_hz), now)
                        bus.publish(keys.veh_intent(site, spec.id), intent.encode())
                        sent["intent"] += 1
                gen_ms.append((time.perf_counter() - g) * 1e3)
                k += 1
            end_ns = time.time_ns()
            cpu1 = {name: _cpu_s(pid) for name, pid in pids.items()}
            threads1 = _thread_cpu_s(cloud.pid) if cpu0 is not None else {}
            time.sleep(1.5)  # the last frames and one more Health
            cloud.terminate()
            try:
                cloud.wait(30)
            except subprocess.TimeoutExpired:
                cloud.kill()
        cloud_summary = json.loads(summ.read_text()) if summ.exists() else {}
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        for fh in logs:
            fh.close()

    with lock:
        during = [f for f in frames if start_ns <= f["cycle_start_ns"] <= end_ns]
        last_health = health[-1].counters if health else {}
        paths = dict(paths_sent)
    window_s = (end_ns - start_ns) / 1e9
    risk_ms = [(f["sent_ns"] - f["cycle_start_ns"]) / 1e6 for f in during]
    cycle_ms = [(paths.get(f["cycle_start_ns"], f["sent_ns"]) - f["cycle_start_ns"]) / 1e6 for f in during]
    def ages_ms(prefix: str) -> list[float]:
        return [(f["cycle_start_ns"] - s) / 1e6 for f in during for src, s in f["stamps"].items()
                if src.startswith(prefix)]
    age_rsu, age_veh = ages_ms("rsu/"), ages_ms("veh/")
    received = cloud_summary.get("received", {})
    kinds = [(getattr(keys.parse(kk), "kind", ""), v) for kk, v in received.items()]
    recv = {kind: sum(v for k, v in kinds if k == kind) for kind in ("objects", "state", "intent")}
    drops = {kk: v for kk, v in last_health.items() if (kk.startswith("rejected:") or kk in ("inbox_overflow",
             "link_dropped")) and v}
    drops.update({f"summary_{kk}": v for kk, v in cloud_summary.get("rejected", {}).items()})
    drops["summary_inbox_overflow"] = cloud_summary.get("inbox_overflow")
    core = cloud_summary.get("core", {})
    cpu_ms = {}  # CPU per RiskMap in the window [ms]: what each process needs, whatever else the host runs
    for name in pids:
        a, b = (cpu0 or {}).get(name), cpu1.get(name)
        cpu_ms[name] = round((b - a) * 1e3 / len(during), 2) if a is not None and b is not None and during else None
    cloud_threads = {name: round((v - threads0.get(name, 0.0)) * 1e3 / len(during), 2)
                     for name, v in sorted(threads1.items()) if during and v > threads0.get(name, 0.0)}
    return {
        "bench": "load", "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
        "load": {"rsus": args.rsus, "objects_per_rsu": args.objects, "icvs": args.icvs, "rate_hz": args.rate_hz,
                 "duration_s": args.duration, "warmup_s": args.warmup, "cloud_cycle": args.cycle,
                 "note": "load generator in the same machine as the cloud; shared memory transport at zenoh's default"},
        "generator_ms_p50": _ms(gen_ms, 50), "generator_ms_max": round(max(gen_ms), 3) if gen_ms else None,
        "sent": sent, "cloud_received": recv,
        "riskmaps": len(during), "riskmap_rate_hz": round(len(during) / window_s, 2),
        "riskmap_ms_p50": _ms(risk_ms, 50), "riskmap_ms_p90": _ms(risk_ms, 90),
        "cycle_ms_p50": _ms(cycle_ms, 50), "cycle_ms_p90": _ms(cycle_ms, 90), "cycle_ms_p99": _ms(cycle_ms, 99),
        "input_age_rsu_ms_p50": _ms(age_rsu, 50), "input_age_rsu_ms_p90": _ms(age_rsu, 90),
        "input_age_veh_ms_p50": _ms(age_veh, 50), "input_age_veh_ms_p90": _ms(age_veh, 90),
        "drops": drops, "stale_inputs": core.get("stale_inputs"), "plans": core.get("plans"),
        "cpu_ms_per_riskmap": cpu_ms, "cloud_threads_cpu_ms_per_riskmap": cloud_threads,
        "cloud_kernels": core.get("kernels"), "cloud_kernels_load_s": core.get("kernels_load_s"),
        "cloud_ticks_late": cloud_summary.get("ticks_late"),
        "cloud_tick_late_ms_max": cloud_summary.get("tick_late_ms_max"),
        "in_process_stages": where_time_goes(load),
    }


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench load", description="One cloud agent under RSU and ICV load over real zenoh: "
                  "its output rate, cycle time, input age and every drop; and where its time goes.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--rsus", type=int, default=8, help="roadside units")
    p.add_argument("--objects", type=int, default=200, help="detections per roadside frame")
    p.add_argument("--icvs", type=int, default=50, help="vehicles (a state each tick, an intent each second)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="roadside and vehicle rate")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of load measured")
    p.add_argument("--warmup", type=float, default=8.0,
                   help="seconds of the same load before them, not measured: the cloud brings in its compiled "
                        "kernels once its ticks took a quarter of a second (cloud_agent.kernels), which at a third "
                        "of a slow core holds its ticks back for some 5 s")
    p.add_argument("--cycle", choices=["periodic", "event"], default="periodic", help="the cloud's cycle")
    p.add_argument("--scenario", default="occluded-pedestrian", help="the site")
    p.add_argument("--out", default=None, help="JSON file (default runs/bench-load-<time>.json)")
    args = p.parse_args(argv)

    def body() -> int:
        for name in ("rsus", "objects", "icvs"):
            if getattr(args, name) < 0 or (name == "objects" and args.objects > 1000):
                raise VrcError(f"--{name} {getattr(args, name)} is out of range")
        if not (0.5 <= args.rate_hz <= 100) or args.duration <= 0 or not args.warmup >= 0:
            raise VrcError("--rate-hz must be in [0.5, 100], --duration > 0 and --warmup >= 0")
        out = Path(args.out or f"runs/bench-load-{time.strftime('%Y%m%d-%H%M%S')}.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        cal = calibration.measure()
        with tempfile.TemporaryDirectory() as tmp:
            res = run(args, Path(tmp))
        res["calibration"] = cal
        out.write_text(json.dumps(res, indent=2))
        st = res["in_process_stages"]
        print(f"load: {args.rsus} RSUs x {args.objects} objects + {args.icvs} ICVs at {args.rate_hz:g} Hz, "
              f"{args.duration:g} s after {args.warmup:g} s of warm-up, cloud {args.cycle}; its compiled kernels "
              f"{res['cloud_kernels']}" + (f" (loaded in {res['cloud_kernels_load_s']:.2f} s)"
                                           if res["cloud_kernels_load_s"] else ""))
        print(f"cloud RiskMap rate {res['riskmap_rate_hz']} Hz ({res['riskmaps']} frames); cycle p50/p90/p99 "
              f"{res['cycle_ms_p50']} / {res['cycle_ms_p90']} / {res['cycle_ms_p99']} ms (RiskMap out at "
              f"{res['riskmap_ms_p50']} / {res['riskmap_ms_p90']} ms)")
        print(f"input age at the cycle start p50/p90: rsu {res['input_age_rsu_ms_p50']} / "
              f"{res['input_age_rsu_ms_p90']} ms, veh {res['input_age_veh_ms_p50']} / {res['input_age_veh_ms_p90']} ms")
        print("CPU per RiskMap in the window (ms, all threads): " + ", ".join(
            f"{k} {v}" for k, v in res["cpu_ms_per_riskmap"].items()) + "; the cloud's threads: " + ", ".join(
            f"{k} {v}" for k, v in res["cloud_threads_cpu_ms_per_riskmap"].items()))
        print(f"sent {res['sent']}, the cloud received {res['cloud_received']}; drops {res['drops']}; "
              f"stale inputs {res['stale_inputs']}")
        print("where a tick's time goes (in process, p50 ms): " + ", ".join(
            f"{k[:-7]} {v}" for k, v in st.items() if k.endswith("_ms_p50")))
        calibration.report(cal, out)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
