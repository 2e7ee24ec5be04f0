"""Live and virtual time agree on the safety experiment: for two points of the sweep,
the maximum safe initial speed is found in virtual time (a scan to 0.1 m/s,
seeded), then real launches (router, roadside unit, cloud and vehicle as
separate processes over zenoh) 0.5 m/s below and above it must end safe and unsafe
respectively, as the virtual-time runs at those speeds do.

They agree because both run the same cores on the same time grid: every agent ticks
on t0 + k * period, a roadside unit's sample is the scene at its grid instant with
noise drawn for that sample, and in virtual time a message arrives 1 ms after it was
sent, so it is used on the same tick as live (see vrc/sim.py). Two launches per point: the
one below runs the point's whole scenario (about 7 s: safe to its end), the one above until
AFTER_CONTACT_S past the instant virtual time's run touches the pedestrian (about 5 s: what
follows a contact cannot undo it). The module takes under 2 minutes on a 2-core machine (the
virtual-time searches about a sixth of it; their splines once took a dense, multi-threaded solve that
a busy host made minutes long)."""

from __future__ import annotations

import json
import math
import warnings

import pytest

from cloud_agent.core import CloudConfig
from common.scenario import parse_scenario
from vehicle_agent.core import VehicleConfig
from vrc import experiment as E
from vrc.sim import TRANSIT_MS

pytestmark = pytest.mark.live

SEED = 7
MARGIN_MPS = 0.5
# the closest a message lands to the tick that uses it is about 20 ms (vehicle ticks 45 ms, the
# cloud's cycle 20 ms after the roadside instants, latencies in multiples of 50 ms)
STALL_MS = 15.0
ATTEMPTS = 3
# a run this far off virtual time's timing was not stalled for a moment (whole-host stalls of
# 80-160 ms were measured) but ran on a saturated host: running it again would end the same way
SATURATED_MS = 300.0
# (scheme, vehicle-cloud latency [ms]): onboard only, and the full cloud scheme 50 ms late each way
# (scheme 2, the RiskMap alone, ran here too; it is left to virtual time for the suite's time: the
# live runs test the timing model, which the two schemes share).
# Safety is not monotone in speed near the maximum (docs/network.md, "The safety experiment"): at several
# other points (scheme 2 at 0 and 100 ms, scheme 3 at 0, 100, 200 and 300 ms) virtual time itself
# is safe 0.5 m/s above its maximum, so a live run there cannot be held to "unsafe".
# The third number is where each scan starts: 0.8 m/s under the maximum the experiment finds there
# (8.8 and 10.8 m/s, from 4 m/s), the same maximum in 10 virtual runs instead of 20 or more; a model
# whose maximum moved under it fails as "below range", never silently.
POINTS = [(1, 0, 8.0), (3, 50, 10.0)]
# the run above the maximum ends this long after virtual time's contact with the pedestrian: live runs
# on virtual time's tick grid, so its contact comes on the same tick or the next (a run more than 15 ms
# off that timing is run again); the rest of the scenario's 4 s tail after the arrival (experiment.TAIL_S)
# is not needed to find the contact
AFTER_CONTACT_S = 1.5


class LiveRerun(UserWarning):
    """A live run was run again because the host stalled it."""


@pytest.fixture(scope="module")
def base():
    return E.load_base()


def path_use_tick_ms(sc, latency_ms: float) -> float:
    """After a roadside instant, the vehicle tick [ms] on which virtual time uses the cloud's
    path from that instant's frame: the cloud's cycle runs cycle_offset_s after the instant,
    its path arrives latency + TRANSIT_MS later, the vehicle ticks tick_offset_s + k / rate_hz
    after the instant. A live path that arrives after that tick is used a tick later than in
    virtual time: the live run then no longer models the same system."""
    cloud, vehicle = CloudConfig.from_dict(sc.cloud), VehicleConfig.from_dict(sc.vehicle)
    arrives = cloud.cycle_offset_s * 1e3 + latency_ms + TRANSIT_MS
    first, period = vehicle.tick_offset_s * 1e3, 1e3 / vehicle.rate_hz
    return first + math.ceil((arrives - first) / period) * period


def _launch(procs, tmp_path, base, scheme: int, latency_ms: int, speed: float, attempt: int,
            duration_s: float | None = None) -> tuple[dict, str, float]:
    """One live run (of ``duration_s`` scenario seconds, else the scenario's): the vehicle's summary
    and how far it strayed from virtual time's timing [ms]: the latest any agent's tick ran, or how
    much later than the tick virtual time uses them one path in ten reached the vehicle, whichever is
    more."""
    name = f"s{scheme}-{latency_ms}ms-{speed:.2f}-{attempt}"
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(E.scenario_toml(base, scheme, speed))
    out = tmp_path / name
    argv = ["launch", str(scenario), "--seed", str(SEED), "--out", str(out), "--no-record", "--quiet"]
    if latency_ms:
        argv += ["--latency", f"{latency_ms}ms"]
    if duration_s is not None:
        argv += ["--duration", repr(duration_s)]
    res = procs.run(*argv, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"], summary["failures"]
    late = {a: info["summary"]["tick_late_ms_max"] for a, info in summary["agents"].items()
            if "tick_late_ms_max" in (info.get("summary") or {})}
    assert set(late) >= {"cloud/cloud", "rsu/rsu-1", "veh/icv-1"}, late
    veh = summary["vehicles"]["veh/icv-1"]
    timing = veh.get("path_timing") or {}
    if timing.get("n"):  # a cloud scheme: its paths must land before the tick that uses them
        use_at = path_use_tick_ms(parse_scenario(E.point_table(base, scheme, speed)), latency_ms)
        late["paths (e2e p90 past the tick that uses them)"] = timing["e2e_p90_ms"] - use_at
    worst = max(late, key=late.get)
    return veh, worst, late[worst]


def _live_outcome(procs, tmp_path, base, scheme: int, latency_ms: int, speed: float, collides: bool,
                  duration_s: float | None = None) -> dict:
    """The live run at ``speed``. A run that ends otherwise than ``collides`` (with the
    pedestrian, as virtual time's run does) while some
    tick ran more than STALL_MS late, or while one path in ten reached the vehicle after
    the tick virtual time uses it on, is run again (up to ATTEMPTS in all): the host
    stalled, so it was not the real-time system virtual time models. A run that
    disagrees with its timing within the model is the answer at once. When every
    attempt strayed, or one strayed more than SATURATED_MS, the test is skipped with
    the figures: that host could not run the system virtual time models, so the two
    cannot be compared there."""
    strayed = []
    for attempt in range(ATTEMPTS):
        veh, worst, late_ms = _launch(procs, tmp_path, base, scheme, latency_ms, speed, attempt, duration_s)
        agrees = veh["collided"] is collides and (not collides or E.PEDESTRIAN_ID in veh["collisions"])
        if agrees or late_ms <= STALL_MS:
            return veh
        strayed.append(f"{late_ms:.0f} ms ({worst})")
        # never silent: the rerun and why are in the test report's warnings summary
        ended = f"with a collision {veh['collisions']}" if veh["collided"] else "without a collision"
        warnings.warn(f"scheme {scheme}, {latency_ms} ms, {speed:.2f} m/s: live run {attempt + 1} of {ATTEMPTS} "
                      f"ended {ended} "
                      f"while its timing strayed {late_ms:.1f} ms from virtual time's ({worst}; over "
                      f"{STALL_MS:g} ms: a stalled host)"
                      + ("; running it again" if attempt + 1 < ATTEMPTS and late_ms <= SATURATED_MS
                         else "; no more attempts"), LiveRerun, stacklevel=2)
        if late_ms > SATURATED_MS:
            break
    # every attempt ran off virtual time's timing: this host could not run the real-time system
    # here (a saturated or stalled host), so live and virtual time cannot be compared on it; said
    # in the report as a skip with the figures, never as a pass
    pytest.skip(f"scheme {scheme}, {latency_ms} ms, {speed:.2f} m/s: {len(strayed)} live run(s) strayed from "
                f"virtual time's timing by more than {STALL_MS:g} ms ({', '.join(strayed)}): a host that cannot "
                "run the real-time system")


@pytest.mark.parametrize("scheme, latency_ms, scan_from", POINTS)
def test_live_runs_agree_with_the_virtual_time_maximum(procs, tmp_path, base, scheme, latency_ms, scan_from):
    b = E.max_safe_speed(base, scheme, latency_ms, 0.0, lo=scan_from, hi=16.0, tol=0.1, seed=SEED)
    assert b.censored == "", b  # a maximum inside the range, or there is nothing to compare
    v_max = b.max_safe
    lo_v, hi_v = v_max - MARGIN_MPS, v_max + MARGIN_MPS
    virt_lo = E.run_point(base, scheme, lo_v, latency_ms, 0.0, SEED)
    virt_hi = E.run_point(base, scheme, hi_v, latency_ms, 0.0, SEED)
    where = f"scheme {scheme}, {latency_ms} ms, virtual-time max safe {v_max:.2f} m/s"
    # what the live runs are held to: virtual time itself says safe below and unsafe above
    assert virt_lo.safe and not virt_hi.safe, \
        f"{where}: virtual time at {lo_v:.2f} / {hi_v:.2f} m/s: {virt_lo}, {virt_hi}"
    below = _live_outcome(procs, tmp_path, base, scheme, latency_ms, lo_v, collides=False)
    whole = parse_scenario(E.point_table(base, scheme, hi_v)).duration_s
    contact = virt_hi.collisions.get(E.PEDESTRIAN_ID)
    until = whole if contact is None else min(whole, round(contact + AFTER_CONTACT_S, 3))
    above = _live_outcome(procs, tmp_path, base, scheme, latency_ms, hi_v, collides=True, duration_s=until)
    assert below["collided"] is False, f"{where}: live run at {lo_v:.2f} m/s collided: {below['collisions']} " \
                                       f"(virtual time: min gap {virt_lo.min_gap_pedestrian_m:.3f} m)"
    assert above["collided"] is True, (f"{where}: live run at {hi_v:.2f} m/s ended safe, min gap "
                                       f"{above['min_gap_pedestrians_m']} (virtual time: collided at "
                                       f"{virt_hi.collisions})")
    assert E.PEDESTRIAN_ID in above["collisions"]
    if scheme == 1:
        assert below["mode_timeline"] == []  # no cloud data, no mode machine
    else:
        modes = [m["mode"] for m in below["mode_timeline"] if m["t_s"] > 0]
        assert "minimal_risk" not in modes, below["mode_timeline"]  # the cloud's data kept coming
