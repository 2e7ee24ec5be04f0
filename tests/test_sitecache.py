"""The on-disk site cache: the same site as a build, a new key for new parameters or
code, and a bad file is built again."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from common import sitecache
from common.scenario import load_scenario
from common.sitemap import build_site


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("VRC_CACHE_DIR", str(tmp_path))
    return tmp_path / "sites"


def _same(a, b):
    assert a.layout_id == b.layout_id and a.params == b.params
    np.testing.assert_array_equal(a.anchors, b.anchors)
    assert a.routes.keys() == b.routes.keys()
    for k in a.routes:
        np.testing.assert_array_equal(a.routes[k].nodes, b.routes[k].nodes)
        np.testing.assert_array_equal(a.routes[k].xy, b.routes[k].xy)


def test_a_cached_site_is_the_built_one(cache):
    params = load_scenario("occluded-pedestrian").site_params
    first = sitecache.load_site(params)
    files = list(cache.glob("*.pickle"))
    assert len(files) == 1
    again = sitecache.load_site(params)
    _same(again, build_site(params))
    _same(first, again)
    assert list(cache.glob("*.pickle")) == files


def test_other_parameters_or_code_are_another_key(cache, monkeypatch):
    params = load_scenario("occluded-pedestrian").site_params
    other = dataclasses.replace(params, lane_width_m=params.lane_width_m + 1e-9)
    assert sitecache.site_key(params) != sitecache.site_key(other)
    _same(sitecache.load_site(other), build_site(other))
    assert len(list(cache.glob("*.pickle"))) == 2
    k = sitecache.site_key(params)
    monkeypatch.setattr(sitecache, "FORMAT", sitecache.FORMAT + 1)
    assert sitecache.site_key(params) != k


def test_a_bad_or_foreign_file_is_built_again(cache):
    params = load_scenario("occluded-pedestrian").site_params
    path = cache / f"{sitecache.site_key(params)}.pickle"
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a pickle")
    _same(sitecache.load_site(params), build_site(params))
    other = dataclasses.replace(params, site_id="elsewhere")
    path.write_bytes(pickle.dumps((sitecache.site_key(params), build_site(other))))  # right key, wrong site
    site = sitecache.load_site(params)
    assert site.params == params
    with open(path, "rb") as fh:
        assert pickle.load(fh)[1].params == params  # written anew


def test_off_builds_every_time(tmp_path, monkeypatch):
    monkeypatch.setenv("VRC_CACHE_DIR", "off")
    assert sitecache.cache_dir() is None
    params = load_scenario("occluded-pedestrian").site_params
    _same(sitecache.load_site(params), build_site(params))


def test_an_unwritable_cache_still_gives_the_site(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("VRC_CACHE_DIR", str(blocker))  # sites/ cannot be made under a file
    params = load_scenario("occluded-pedestrian").site_params
    _same(sitecache.load_site(params), build_site(params))
