"""``vrc bench planners --scenario`` on real frames: a V2X-Seq-TFD sample scene imported, a few
of its frames planned by RiskOcc, the lattice baselines and the full-graph baselines (the whole
table is a benchmark; see docs/results.md). Checks what must hold whatever the timing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cloud_agent.baselines import AnchorGraph
from common.scenario import load_scenario
from vrc.bench import planners as bench_planners

SAMPLE = Path(__file__).parent / "data" / "v2x-seq-tfd-sample"
LATTICE = ("riskocc", "riskocc-paper", "riskocc-global", "astar", "dijkstra", "arastar", "lpastar")
GRAPH = ("astar-graph", "dijkstra-graph", "arastar-graph", "lpastar-graph")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> list[Path]:
    importer = pytest.importorskip("vrc.importers.v2x_seq")
    out = tmp_path_factory.mktemp("real")
    paths = []
    for scene in ("1001", "1002"):
        importer.import_scene(SAMPLE, scene, out / f"scene{scene}.toml")
        paths.append(out / f"scene{scene}.toml")
    return paths


# both benches of the imported scenes on one xdist worker: another would import them again
SHARES_SCENES = pytest.mark.xdist_group("bench-planners-real-scenes")


def lattice_edges_in_graph(site) -> bool:
    """Every preset edge of every route lattice is an edge of the full graph (or stays on one anchor)."""
    g = AnchorGraph.of_site(site)
    for r in site.routes.values():
        for i in range(r.rows - 1):
            for c in np.flatnonzero(r.preset[i]):
                for cc in range(max(c - 1, 0), min(c + 2, r.cols)):
                    u, v = int(r.nodes[i, c]), int(r.nodes[i + 1, cc])
                    if r.preset[i + 1, cc] and u != v and v not in g.nbrs[u]:
                        return False
    return True


@SHARES_SCENES
def test_bench_on_real_frames(scenes, tmp_path, capsys):
    out = tmp_path / "real.json"
    argv = ["--scenario", str(scenes[0]), "--frames", "3", "--repeat", "1", "--no-pin", "--out", str(out)]
    assert bench_planners.main(argv) == 0
    d = json.loads(out.read_text())
    assert d["frames"] == 3 and d["scenario"] == "v2x-seq-tfd-1001"
    assert set(d["planners"]) == set(LATTICE + GRAPH)
    site = load_scenario(str(scenes[0])).site
    assert d["anchors"] == site.n_anchors == d["graph"]["anchors"]
    pf = d["per_frame"]
    for name in LATTICE + GRAPH:
        assert all(x > 0 for x in pf[name]["length_m"]), name
        assert all(x >= 0 for x in pf[name]["clearance_m"]), name
    for k in range(3):  # the four full-graph searches are optimal on one graph: one cost
        costs = [pf[n]["cost"][k] for n in GRAPH]
        assert max(costs) - min(costs) <= 1e-9 * max(costs)
        assert pf["astar"]["cost"][k] == pytest.approx(pf["riskocc-global"]["cost"][k])
    for name in ("lpastar", "lpastar-graph"):  # the kept search advanced once a frame, by its timed run
        st = d["planners"][name]["lpa_stats"]
        assert st["frames"] == 3 == st["fresh"] + st["repaired"], (name, st)
    if lattice_edges_in_graph(site):  # the graph holds the lattice: its optimum is never dearer
        for k in range(3):
            if pf["astar"]["reached"][k] and pf["astar-graph"]["reached"][k]:
                assert pf["astar-graph"]["cost"][k] <= pf["astar"]["cost"][k] + 1e-9
    printed = capsys.readouterr().out
    assert "| A* (full graph) |" in printed and "65.55" in printed


@SHARES_SCENES
def test_bench_pools_overlapping_scenes_frame_by_frame(scenes, tmp_path):
    """Two scenes, the second from 5 s on (where the sample's scenes stop overlapping): each frame once."""
    out = tmp_path / "both.json"
    argv = ["--scenario", str(scenes[0]), "--scenario", str(scenes[1]), "--from-s", "9.6", "--from-s", "9.6",
            "--all-frames", "--repeat", "1", "--no-pin", "--out", str(out)]
    assert bench_planners.main(argv) == 0
    d = json.loads(out.read_text())
    per_scene = [s["frames"] for s in d["scenarios"]]
    assert [s["scenario"] for s in d["scenarios"]] == ["v2x-seq-tfd-1001", "v2x-seq-tfd-1002"]
    assert 1 <= min(per_scene) and sum(per_scene) == d["frames"] == len(d["per_frame"]["riskocc"]["length_m"])
    assert max(per_scene) <= 5  # only the frames from 9.6 s of a 10 s scene


def test_bench_from_s_is_checked(capsys):
    assert bench_planners.main(["--from-s", "-1"]) == 2
    assert "Error: --from-s" in capsys.readouterr().err
    assert bench_planners.main(["--scenario", "occluded-pedestrian", "--from-s", "1", "--from-s", "2"]) == 2
    assert "Error: --from-s" in capsys.readouterr().err
