"""Every command explains its flags, and a bad argument or file is one line naming
what is wrong, with a non-zero exit."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("cmd", ["roadside", "cloud", "vehicle"])
def test_agent_help_lists_every_common_flag(procs, cmd):
    res = procs.run(cmd, "--help")
    assert res.returncode == 0
    for flag in ("--connect", "--site", "--id", "--scenario", "--t0-ns", "--latency", "--drop", "--summary"):
        assert flag in res.stdout, flag


@pytest.mark.parametrize("cmd", ["launch", "router", "record", "sim"])
def test_tool_help(procs, cmd):
    res = procs.run(cmd, "--help")
    assert res.returncode == 0 and "usage" in res.stdout


@pytest.mark.parametrize("args, needle", [
    (["roadside", "--id", "rsu-9"], "no roadside unit 'rsu-9'"),
    (["vehicle", "--id", "icv-1", "--scenario", "nowhere.toml"], "does not exist"),
    (["vehicle", "--id", "icv-1", "--scenario", "no-such-builtin"], "unknown scenario"),
    (["cloud", "--connect", "localhost:7447"], "tcp/HOST:PORT"),
    (["cloud", "--latency", "fast"], "--latency"),
    (["cloud", "--drop", "1.5"], "--drop"),
    (["cloud", "--link", "veh->cloud: delay=sometimes"], "link"),
    (["cloud", "--site", "a/b"], "--site"),
    (["vehicle"], "--id"),
    (["launch", "--fault", "explode:cloud@1s"], "--fault"),
    (["launch", "--latency", "100-50ms"], "--latency"),
    (["nonsense"], "unknown command"),
])
def test_bad_input_is_one_line_and_nonzero(procs, args, needle):
    res = procs.run(*args, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    err = res.stderr.strip().splitlines()
    assert err and err[0].startswith("Error:"), res.stderr
    assert needle in res.stderr
    assert "Traceback" not in res.stderr


def test_bad_scenario_file_names_the_field(procs, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = 5\n[site]\nid = "s"\n[site.origin]\nlat_deg = 95.0\nlon_deg = 0.0\n')
    res = procs.run("vehicle", "--id", "icv-1", "--scenario", str(bad))
    assert res.returncode == 2
    assert "site.origin.lat_deg" in res.stderr and len(res.stderr.strip().splitlines()) == 1
