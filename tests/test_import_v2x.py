"""``vrc import v2x-seq-tfd``: the two real scenes of the test sample through the whole
system. Every expected figure here is computed from the CSV files themselves (csv
module, pyproj, the geometry helpers), not from the importer's output."""

from __future__ import annotations

import csv
import json
import math
import shutil
import zlib
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer

from common.errors import ConfigError
from common.geometry import Polyline, boxes_corners, convex_distances
from common.messages import ObjectList, decode
from common.scenario import load_scenario
from vrc.cli import main as vrc_main
from vrc.sim import T0_NS, run_virtual

SAMPLE = Path(__file__).parent / "data" / "v2x-seq-tfd-sample"
PART = SAMPLE / "cooperative-vehicle-infrastructure"
SCENES = {"1001": "val", "1002": "train"}


def view_rows(view: str, scene: str) -> list[dict]:
    split = SCENES[scene]
    path = PART / (f"traffic-light/{split}/{scene}.csv" if view == "traffic-light"
                   else f"{view}-trajectories/{split}/data/{scene}.csv")
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def scene_t0(scene: str) -> float:
    return min(float(r["timestamp"]) for v in ("cooperative", "infrastructure", "vehicle") for r in view_rows(v, scene))


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Both scenes imported open loop, and 1001 closed loop, by the command line."""
    out = tmp_path_factory.mktemp("v2x")
    paths = {}
    for scene, loop in (("1001", "open"), ("1002", "open"), ("1001", "closed")):
        p = out / f"s{scene}-{loop}.toml"
        assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", scene, "-o", str(p), "--loop", loop]) == 0
        paths[scene, loop] = p
    return paths


@pytest.fixture(scope="module")
def open_runs(imported):
    return {s: run_virtual(load_scenario(str(imported[s, "open"])), record=True) for s in SCENES}


# the tests that read the module's imports and runs go to one xdist worker: each worker that runs
# one of them would import the three scenes and run two of them again (3-4 s of CPU)
SHARES_IMPORTS = pytest.mark.xdist_group("import-v2x-imported")


def rsu_lists(res) -> list[ObjectList]:
    return [decode(p) for _, k, p in res.published if "/rsu/" in k and k.endswith("/objects")]


@pytest.mark.parametrize("scene", sorted(SCENES))
@SHARES_IMPORTS
def test_every_roadside_frame_carries_the_infrastructure_rows_of_its_timestamp(open_runs, scene):
    t0 = scene_t0(scene)
    want = Counter(round((float(r["timestamp"]) - t0) * 10) for r in view_rows("infrastructure", scene))
    got = Counter()
    for m in rsu_lists(open_runs[scene]):
        k = (m.stamp_ns - T0_NS) / 1e8
        assert abs(k - round(k)) < 1e-6, "an ObjectList off the recording's 10 Hz frames"
        assert round(k) not in got, "two ObjectLists for one frame"
        got[round(k)] = len(m.objects)
    assert got == want
    assert len(want) == 99  # the sample's infrastructure view lacks one frame: no ObjectList then


@SHARES_IMPORTS
def test_a_position_round_trips_through_wgs84_within_a_centimetre(open_runs):
    rows = view_rows("infrastructure", "1001")
    t0 = scene_t0("1001")
    row = rows[len(rows) // 2]
    k = round((float(row["timestamp"]) - t0) * 10)
    msg = next(m for m in rsu_lists(open_runs["1001"]) if round((m.stamp_ns - T0_NS) / 1e8) == k)
    obj = next(o for o in msg.objects if o.obj_id == zlib.crc32(f"obj-{int(row['id'])}".encode()) & 0x7FFFFFFF)
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32650", always_xy=True)
    x, y = to_utm.transform(obj.lon_deg, obj.lat_deg)
    assert math.hypot(x - float(row["x"]), y - float(row["y"])) < 0.01
    assert obj.cls == {"CAR": "car", "PEDESTRIAN": "pedestrian"}[row["sub_type"]]


@SHARES_IMPORTS
def test_the_recorded_grid_is_offset_and_place_moves_it_to_yizhuang(imported, tmp_path, capsys):
    from pyproj import Geod

    # as recorded, UTM 50N puts the intersection in Inner Mongolia: the dataset's grid is offset
    sc = load_scenario(str(imported["1001", "open"]))
    assert sc.site_params.origin_lat_deg == pytest.approx(42.7235, abs=1e-3)
    assert sc.site_params.origin_lon_deg == pytest.approx(115.9948, abs=1e-3)
    assert "the dataset's grid is offset" in imported["1001", "open"].read_text()
    # --place: the intersection's centre lands where it is put (Yizhuang, Beijing), within 1 m
    out = tmp_path / "placed.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(out), "--place",
                     "39.79,116.51"]) == 0
    assert "origin 39.79000, 116.51000 (lat, lon) where --place put it" in capsys.readouterr().out
    placed = load_scenario(str(out))
    geod = Geod(ellps="WGS84")
    assert geod.inv(placed.site_params.origin_lon_deg, placed.site_params.origin_lat_deg, 116.51, 39.79)[2] < 1.0
    # and the scene's geometry keeps: the ego's recorded start to end, as on the CSV's grid (to its scale, 0.1 %)
    ego = [r for r in view_rows("cooperative", "1001") if r["tag"] == "AV"]
    grid = math.hypot(float(ego[-1]["x"]) - float(ego[0]["x"]), float(ego[-1]["y"]) - float(ego[0]["y"]))
    tr = placed.icvs[0].track
    assert math.hypot(tr.x[-1] - tr.x[0], tr.y[-1] - tr.y[0]) == pytest.approx(grid, rel=1e-3)


@pytest.mark.parametrize("scene", sorted(SCENES))
@SHARES_IMPORTS
def test_open_loop_gaps_are_the_csv_distances(open_runs, imported, scene):
    """The referee's smallest gap from the ego to each tagged agent equals the smallest
    footprint distance over the recorded frames of the cooperative file. Tolerance: the
    UTM grid's scale (0.9997 here: the local frame's metres are 0.03 % longer) and the
    vehicle's 20 Hz states, which sit between the recorded frames."""
    icv = load_scenario(str(imported[scene, "open"])).icv("icv-1")
    ref = open_runs[scene].vehicle("icv-1")["min_gap_m"]
    by = defaultdict(dict)
    for r in view_rows("cooperative", scene):
        by[r["tag"]][r["timestamp"]] = r
    ego = by.pop("AV")
    assert len(by) >= 3
    for tag, track in by.items():
        length = float(np.median([float(r["length"]) for r in track.values()]))
        width = float(np.median([float(r["width"]) for r in track.values()]))
        gaps = [convex_distances(boxes_corners(float(e["x"]), float(e["y"]), float(e["theta"]), icv.length_m,
                                               icv.width_m)[None],
                                 boxes_corners(float(r["x"]), float(r["y"]), float(r["theta"]), length, width)[None])[0]
                for ts, r in track.items() if (e := ego.get(ts)) is not None]
        want = min(gaps)
        got = ref[tag.lower().replace("_", "-")]
        assert abs(got - want) <= 0.015 + 0.001 * want, (tag, got, want)
    assert open_runs[scene].vehicle("icv-1")["collided"] is False  # the recorded drive touched nobody


@SHARES_IMPORTS
def test_open_loop_ego_stays_on_its_recorded_trajectory(open_runs):
    """Its last state is where the recording's last AV row is (UTM -> WGS84 -> local)."""
    res = open_runs["1002"]
    states = [decode(p) for _, k, p in res.published if "/veh/icv-1/state" in k]
    ego = [r for r in view_rows("cooperative", "1002") if r["tag"] == "AV"]
    last = max(ego, key=lambda r: float(r["timestamp"]))
    end = max(states, key=lambda m: m.stamp_ns)
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32650", always_xy=True)
    x, y = to_utm.transform(end.lon_deg, end.lat_deg)
    assert math.hypot(x - float(last["x"]), y - float(last["y"])) < 0.05
    assert (end.stamp_ns - T0_NS) / 1e9 > 9.9  # to the end of the scene


@pytest.mark.parametrize("loop", ["open", "closed"])
@SHARES_IMPORTS
def test_sim_of_an_imported_scene_runs_to_the_end(imported, loop, capsys):
    assert vrc_main(["sim", str(imported["1001", loop]), "--latency", "100ms"]) == 0
    out = json.loads(capsys.readouterr().out)
    veh = out["vehicles"]["icv-1"]
    assert out["agents"]["veh/icv-1"] >= 200  # 20 Hz states and 1 Hz intentions over 10 s
    assert out["agents"]["rsu/rsu-1"] >= 99
    assert veh["path_timing"]["n"] > 50  # the cloud planned on the observed site's route all along
    assert veh["rejected_layout"] == 0
    if loop == "closed":  # it drove itself: not on the recorded trajectory
        sc = load_scenario(str(imported["1001", loop]))
        x, y, _, _ = sc.icv("icv-1").track.pose(sc.duration_s)
        assert math.hypot(veh["final_xy_m"][0] - x, veh["final_xy_m"][1] - y) > 0.5


@SHARES_IMPORTS
def test_another_scene_of_another_intersection_imports_and_runs(imported, tmp_path, capsys):
    """Not only the sample's layout: scene 1002 moved to another intersection (turned a quarter
    turn, 3 km away, an hour later, another id, a split "test", no traffic-light file) imports,
    its ego comes from the turned arm, and it runs closed loop to the end."""
    dst = tmp_path / "ds" / "cooperative-vehicle-infrastructure"
    cx, cy = 417700.0, 4730600.0
    for view in ("cooperative", "infrastructure", "vehicle"):
        rows = view_rows(view, "1002")
        header = list(rows[0])
        out = [",".join(header)]
        for r in rows:
            dx, dy = float(r["x"]) - cx, float(r["y"]) - cy
            r["x"], r["y"] = f"{cx + 3000.0 - dy:.6f}", f"{cy + 500.0 + dx:.6f}"  # a quarter turn left
            r["theta"] = f"{float(r['theta']) + math.pi / 2:.6f}"
            r["v_x"], r["v_y"] = f"{-float(r['v_y']):.6f}", f"{float(r['v_x']):.6f}"
            r["timestamp"] = f"{float(r['timestamp']) + 3600.0:.1f}"
            r["intersect_id"] = "elsewhere#3-4_po"
            out.append(",".join(r[h] for h in header))
        path = dst / f"{view}-trajectories/test/data/2077.csv"
        path.parent.mkdir(parents=True)
        path.write_text("\n".join(out) + "\n")
    scene = tmp_path / "s2077.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(tmp_path / "ds"), "--scene", "2077", "-o", str(scene),
                     "--loop", "closed"]) == 0
    assert "scene 2077 at elsewhere#3-4_po: 100 frames" in capsys.readouterr().out
    turned, orig = load_scenario(str(scene)), load_scenario(str(imported["1002", "open"]))
    assert turned.site_id == "elsewhere-3-4-po" and not turned.signals
    turn = {"N": "W", "W": "S", "S": "E", "E": "N"}  # a quarter turn left moves each arm so
    assert turned.icvs[0].approach == turn[orig.icvs[0].approach]
    assert turned.icvs[0].maneuver == orig.icvs[0].maneuver
    assert vrc_main(["sim", str(scene)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["agents"]["rsu/rsu-1"] >= 98 and out["vehicles"]["icv-1"]["path_timing"]["n"] > 50


@SHARES_IMPORTS
def test_the_truth_associates_the_views(imported):
    """The cooperative tracks are one actor each; the vehicle-side copies of them are not
    actors again; every infrastructure track is some actor's or its own; the ego is none."""
    sc = load_scenario(str(imported["1001", "open"]))
    ids = [a.id for a in sc.actors]
    coop = {r["tag"] for r in view_rows("cooperative", "1001")} - {"AV"}
    assert {t.lower().replace("_", "-") for t in coop} <= set(ids)
    copies = {r["car_side_id"] for r in view_rows("cooperative", "1001")}
    assert not {f"veh-{c}" for c in copies} & set(ids)
    veh_others = {r["id"] for r in view_rows("vehicle", "1001") if r["tag"] == "OTHERS"}
    assert len(ids) <= len(coop) + len(veh_others) + len({r["id"] for r in view_rows("infrastructure", "1001")})
    assert all(not i.startswith("av") for i in ids)


@SHARES_IMPORTS
def test_observed_site_covers_the_recorded_vehicles_of_both_scenes(imported):
    sc = load_scenario(str(imported["1001", "open"]))
    site = sc.site
    assert set(site.routes) == {"W-straight"}
    route = site.routes["W-straight"]
    assert route.nodes.max() < site.n_anchors and site.static == []
    msg = site.to_message()  # the same SiteMap message, without the parametric builder's numbers
    assert msg.params == {} and len(msg.anchors_array()) == site.n_anchors and msg.layout_id == site.layout_id
    # the ego's recorded path is the route's centre column
    track = sc.icv("icv-1").track
    centre = route.xy[:, route.lane_centre_col(route.legal_lanes[0])]
    _, lateral = Polyline(centre).project_many(track.xy)
    assert np.abs(lateral).max() < 0.3
    # the other scene's moving cars drive on anchors: within the resolution of one
    t1002 = load_scenario(str(imported["1002", "open"]))
    for a in t1002.actors:
        if a.cls == "car" and np.ptp(a.track.x) > 10 and np.hypot(a.track.x, a.track.y).max() < 60:
            xy = a.track.xy
            near = np.min(np.linalg.norm(xy[:, None, :] - site.anchors[None], axis=2), axis=1)
            assert np.mean(near < 1.9) > 0.9, a.id


# --------------------------------------------------------------------------- bad input
def broken_copy(tmp_path, scene="1001", view="infrastructure", edit=None, remove=False) -> Path:
    root = tmp_path / "ds"
    shutil.copytree(SAMPLE, root)
    path = root / "cooperative-vehicle-infrastructure" / f"{view}-trajectories/{SCENES[scene]}/data/{scene}.csv"
    if remove:
        path.unlink()
    else:
        lines = path.read_text().splitlines()
        edit(lines)
        path.write_text("\n".join(lines) + "\n")
    return root


def _set(lines, n, field, value):
    header = lines[0].split(",")
    cells = lines[n - 1].split(",")
    cells[header.index(field)] = value
    lines[n - 1] = ",".join(cells)


BAD = {
    "unknown type": (dict(edit=lambda ls: _set(ls, 5, "type", "TRAIN")), "line 5", "unknown type 'TRAIN'"),
    "empty field": (dict(edit=lambda ls: _set(ls, 7, "x", "")), "line 7", "empty field 'x'"),
    "not a number": (dict(edit=lambda ls: _set(ls, 8, "theta", "north")), "line 8", "'theta' is not a number"),
    "short row": (dict(edit=lambda ls: ls.__setitem__(3, ls[3].rsplit(",", 2)[0])), "line 4", "expected 16 fields"),
    "out of order": (dict(edit=lambda ls: ls.insert(5, ls.pop(2))), "line 6", "out of order"),
    "missing column": (dict(edit=lambda ls: ls.__setitem__(0, ls[0].replace("theta", "heading"))), "line 1",
                       "missing column(s) theta"),
    "missing view": (dict(view="vehicle", remove=True), "vehicle-trajectories/val/data/1001.csv", "missing"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_file_is_one_error_line_naming_file_and_line(tmp_path, capsys, case):
    kw, where, what = BAD[case]
    root = broken_copy(tmp_path, **kw)
    rc = vrc_main(["import", "v2x-seq-tfd", str(root), "--scene", "1001", "-o", str(tmp_path / "s.toml")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("Error: "), err
    assert where in err and what in err, err
    if "view" not in kw:
        assert "infrastructure-trajectories/val/data/1001.csv" in err
    assert not (tmp_path / "s.toml").exists()


def test_fields_the_importer_does_not_need_may_be_empty(tmp_path, capsys):
    """An empty sub-type is classed by its type; empty z and height are not used."""
    def edit(lines):
        for f in ("sub_type", "z", "height"):
            _set(lines, 5, f, "")
    root = broken_copy(tmp_path, edit=edit)
    assert vrc_main(["import", "v2x-seq-tfd", str(root), "--scene", "1001", "-o", str(tmp_path / "s.toml")]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("seed", range(6))
def test_a_damaged_cell_is_an_error_line_or_imports_never_a_crash(tmp_path, capsys, seed):
    """A random cell of a random file of the scene set to garbage, an extreme number or
    nothing: exit 0 (a field the importer does not need, or a row it leaves out) or one
    Error line and exit 2."""
    import random

    rng = random.Random(seed)
    view = rng.choice(["cooperative", "infrastructure", "vehicle"])

    def edit(lines):
        n = rng.randrange(2, len(lines) + 1)
        field = rng.choice(lines[0].split(","))
        _set(lines, n, field, rng.choice(["", "nan", "1e400", "-4e6", "x", "9" * 30]))

    root = broken_copy(tmp_path, view=view, edit=edit)
    rc = vrc_main(["import", "v2x-seq-tfd", str(root), "--scene", "1001", "-o", str(tmp_path / "s.toml")])
    err = capsys.readouterr().err
    assert (rc == 0 and err == "") or (rc == 2 and err.startswith("Error: ") and err.count("\n") == 1), err
    if rc == 0:
        load_scenario(str(tmp_path / "s.toml"))


def test_duplicate_rows_are_counted_and_skipped(tmp_path, capsys):
    root = broken_copy(tmp_path, edit=lambda ls: ls.insert(3, ls[2]))
    assert vrc_main(["import", "v2x-seq-tfd", str(root), "--scene", "1001", "-o", str(tmp_path / "s.toml")]) == 0
    assert "duplicate_rows 1" in capsys.readouterr().out


@SHARES_IMPORTS
def test_bad_arguments_and_a_missing_data_file(tmp_path, capsys, imported):
    for argv, needle in ((["--scene", "9999"], "scene '9999'"), (["--scene", "1001", "--utm-zone", "99X"], "UTM zone"),
                         (["--scene", "../x"], "not a scene id")):
        rc = vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), *argv, "-o", str(tmp_path / "s.toml")])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("Error: ") and needle in err, err
    assert vrc_main(["import", "v2x-seq-tfd", str(tmp_path), "--scene", "1001", "-o", str(tmp_path / "s.toml")]) == 2
    assert "not a V2X-Seq-TFD folder" in capsys.readouterr().err
    # a scenario whose data file is gone says which key names it
    toml = tmp_path / "moved.toml"
    shutil.copy(imported["1001", "open"], toml)
    with pytest.raises(ConfigError, match=r"site\.data: data file .*moved|site\.data: data file"):
        load_scenario(str(toml))


# --------------------------------------------------------------------------- live
@pytest.mark.live
def test_launch_of_an_imported_scene_over_real_processes(tmp_path, procs):
    scene = tmp_path / "s1002.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1002", "-o", str(scene)]) == 0
    out = tmp_path / "run"
    res = procs.run("launch", str(scene), "--no-picture", "--out", str(out), timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"], summary["failures"]
    assert summary["duration_s"] == 10.0
    veh = summary["vehicles"]["veh/icv-1"]
    assert veh["collided"] is False
    # the recording's 100 frames, live: a starved host may skip a grid instant now and then (a periodic
    # tick more than half a period late skips to the next one; at a third of a core 94 were sent)
    assert summary["agents"]["rsu/rsu-1"]["summary"]["core"]["frames"] >= 90
    assert (out / "s1002.npz").is_file()  # the run folder's copy of the scenario loads
    load_scenario(str(out / "scenario.toml"))
    from runtime.recording import read_attachments

    assert set(read_attachments(str(out / "traffic.mcap"))) >= {"scenario.toml", "s1002.npz"}


# --------------------------------------------------------------------------- an HD map
def synthetic_hdmap(path: Path) -> dict:
    """A small map in the dataset's format, in its UTM metres: a lane into the
    intersection whose signal (lane 23182993_1_-1) is red in every frame of 1001, with
    its stop line; a second stop line; a crosswalk; a lane where no car was seen."""
    ego = next(r for r in view_rows("cooperative", "1001") if r["tag"] == "AV")
    x0, y0 = float(ego["x"]), float(ego["y"])
    far = [[x0 - 120.0, y0 + 60.0], [x0 - 120.0, y0 + 100.0]]
    hd = {"LANE": {"23182993_1_-1": {"centerline": [f"({x0 + 40.0}, {y0 + 40.0})", f"({x0 + 40.0}, {y0 + 20.0})"],
                                     "turn_direction": "NONE"},
                   "empty-road": {"centerline": far}},
          "STOPLINE": {"s1": {"centerline": [[x0 + 38.0, y0 + 20.5, 0.0], [x0 + 42.0, y0 + 20.5, 0.0]]},
                       "s2": {"centerline": [[x0 + 5.0, y0 - 3.0], [x0 + 5.0, y0 + 3.0]]}},
          "CROSSWALK": {"c1": {"polygon": [[x0, y0 + 10], [x0 + 4, y0 + 10], [x0 + 4, y0 + 14], [x0, y0 + 14]]}}}
    path.write_text(json.dumps(hd))
    return hd


def test_an_hd_map_gives_stop_lines_crosswalks_and_lanes(tmp_path, capsys):
    hd = synthetic_hdmap(tmp_path / "map.json")
    out = tmp_path / "s.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(out), "--hdmap",
                     str(tmp_path / "map.json"), "--site-radius", "200"]) == 0
    assert "static factors {'solid_line': 1}, signals 1" in capsys.readouterr().out
    sc = load_scenario(str(out))
    site = sc.site
    kinds = sorted(f.type for f in site.static)
    assert kinds == ["solid_line"]  # the stop line without a light is a line; the lit one is a signal
    red = [r["color_1"] for r in view_rows("traffic-light", "1001") if r["lane_id"] == "23182993_1_-1"]
    assert set(red) == {"RED"} and len(red) == 100
    (sig,) = sc.signals
    assert sig.rsu == "rsu-1" and sig.states == ("red",) and sig.state_at(9.9) == ("red", -1.0)
    to_wgs = Transformer.from_crs("EPSG:32650", "EPSG:4326", always_xy=True)
    from common.geo import LocalFrame

    frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)

    def local(p):
        lon, lat = to_wgs.transform(p[0], p[1])
        return np.array(frame.to_local(lat, lon))

    assert np.linalg.norm(sig.stop_line[0] - local(hd["STOPLINE"]["s1"]["centerline"][0])) < 0.01
    assert len(site.crosswalks) == 1 and site.crosswalks[0].shape == (4, 2)
    # the lane where no car was seen is road: anchors along it
    a, b = (local(p) for p in hd["LANE"]["empty-road"]["centerline"])
    for f in np.linspace(0.1, 0.9, 5):
        assert np.min(np.linalg.norm(site.anchors - (a + f * (b - a)), axis=1)) < 1.9
    # the cloud and the vehicle run on it
    assert run_virtual(sc, duration_s=2.0).vehicle("icv-1")["rejected_layout"] == 0


def test_a_light_that_turns_green_mid_scene_reaches_the_cloud_as_a_signal(tmp_path, capsys):
    """Lane 23184589_1_-1's light is red for 62 frames of 1001, then green: with its stop line in
    the HD map the scene's signal changes at the first green frame, and the cloud's static layer
    has the stop line as a roadblock until then and not after."""
    heads = [r for r in view_rows("traffic-light", "1001") if r["lane_id"] == "23184589_1_-1"]
    t_green = round(float(next(r for r in heads if r["color_1"] == "GREEN")["timestamp"]) - scene_t0("1001"), 1)
    hx, hy = float(heads[0]["x"]), float(heads[0]["y"])
    hd = {"LANE": {"23184589_1_-1": {"centerline": [[hx - 20.0, hy], [hx, hy]]}},
          "STOPLINE": {"s": {"centerline": [[hx, hy - 3.0], [hx, hy + 3.0]]}}}
    (tmp_path / "map.json").write_text(json.dumps(hd))
    out = tmp_path / "s.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(out), "--hdmap",
                     str(tmp_path / "map.json")]) == 0
    assert "signals 1" in capsys.readouterr().out
    sc = load_scenario(str(out))
    (sig,) = sc.signals
    assert sig.t == (0.0, t_green) and sig.states == ("red", "green")
    from vrc import roster

    res = run_virtual(sc, duration_s=t_green + 1.0)
    cloud = res.runners[roster.unit("cloud", "cloud")].core
    assert cloud.counters["signal_changes"] == 2  # red from the start, then green
    assert not cloud._red  # the roadblock is gone


@pytest.mark.parametrize("text,needle", [
    ("[1, 2]", "expected a JSON object"),
    ('{"LANE": {"l1": {"centerline": [[1, 2]]}}}', "LANE 'l1'.centerline: expected at least 2 points"),
    ('{"STOPLINE": {"s": {"polygon": []}}}', "STOPLINE 's': no 'centerline'"),
    ('{"CROSSWALK": {"c": {"polygon": [["a", "b"], [1, 2]]}}}', "is not [x, y] numbers"),
    ('{"LANE": ', "invalid JSON"),
])
def test_a_bad_hd_map_is_one_error_line(tmp_path, capsys, text, needle):
    (tmp_path / "bad.json").write_text(text)
    rc = vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(tmp_path / "s.toml"),
                   "--hdmap", str(tmp_path / "bad.json")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("Error: bad.json") and err.count("\n") == 1 and needle in err, err


# --------------------------------------------------------------------------- the pure parts
def test_recorded_track_interpolates_holds_and_leaves_the_stage():
    from common.replay import OFFSTAGE_XY, Track, TrackActor

    tr = Track(t=np.array([1.0, 1.1, 2.0]), x=np.array([0.0, 1.0, 5.0]), y=np.zeros(3),
               yaw=np.array([math.pi - 0.1, -math.pi + 0.1, 0.0]), speed=np.array([10.0, 10.0, 0.0]))
    x, _, yaw, v = tr.pose(1.05)
    assert x == pytest.approx(0.5) and v == pytest.approx(10.0)
    assert abs(abs(yaw) - math.pi) < 1e-9  # the shorter way round, not through 0
    assert tr.pose(1.5)[0] == 1.0  # a 0.9 s gap is held, not interpolated
    a = TrackActor("a", "car", 4.0, 2.0, tr)
    assert a.state_at(0.9).x == OFFSTAGE_XY and a.state_at(0.96).x == 0.0  # half a frame before its first pose
    assert a.state_at(2.04).x == 5.0 and a.state_at(2.06).x == OFFSTAGE_XY


@pytest.mark.parametrize("turn,maneuver", [(0.0, "straight"), (math.pi / 2, "left"), (-math.pi / 2, "right")])
def test_ego_route_names_its_approach_and_maneuver(turn, maneuver):
    from vrc.importers.v2x_seq import ego_route

    # northbound (from the south arm) for 20 m, then a quarter circle of 15 m radius
    s = np.linspace(0.0, 20.0, 21)
    th = np.linspace(0.0, turn, 30)
    r = 15.0
    xs = np.concatenate([np.zeros_like(s), (np.cos(th) - 1) * r * np.sign(turn) if turn else np.zeros(30)])
    ys = np.concatenate([s, 20.0 + (np.sin(np.abs(th)) * r if turn else np.linspace(1.0, 30.0, 30))])
    yaw = np.full(len(xs), math.pi / 2)
    ref, approach, man = ego_route({"x": xs, "y": ys, "yaw": yaw}, 1.9)
    assert (approach, man) == ("S", maneuver)
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    assert steps.max() <= 1.9 + 1e-6


def test_parse_table_reads_exponents_and_the_egos_empty_box():
    from vrc.importers.v2x_seq import TRACK_COLUMNS, parse_table

    head = ",".join(TRACK_COLUMNS)
    rows = ["PEK,1.0,7,VEHICLE,,AV,1,2,0,,,,0.5,8.1e-05,0,i", "PEK,1.1,7,VEHICLE,,AV,1,2,0,,,,0.5,0,0,i"]
    t = parse_table("\n".join([head, *rows]) + "\n", "f.csv", "vehicle")
    assert len(t) == 2 and t["v_x"][0] == pytest.approx(8.1e-05) and math.isnan(t["length"][0])
    with pytest.raises(ConfigError, match=r"f\.csv, line 2: empty field 'length'"):
        parse_table("\n".join([head, rows[0].replace(",AV,", ",OTHERS,")]), "f.csv", "vehicle")
