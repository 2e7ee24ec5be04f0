"""``vrc experiment collision-probability`` (vrc/experiment.py): the Wilson score interval
against known values, the variants and the scenario each makes, a variant that must collide,
and a tiny run of the command (a handful of variants; the full run is a benchmark)."""

from __future__ import annotations

import csv

import pytest

from common.errors import ConfigError
from common.scenario import parse_scenario
from vrc import experiment as E

BASE = E.load_base()


# ----------------------------------------------------------------------------- the interval
# (k, n) -> the 95 % Wilson score interval, from the closed form worked by hand and checked
# against scipy.stats.binomtest(k, n).proportion_ci(method="wilson")
KNOWN = {(0, 200): (0.0, 0.0188453), (10, 100): (0.0552291, 0.1743657), (200, 200): (0.9811547, 1.0),
         (1, 12): (0.0148651, 0.3538799), (57, 200): (0.2269500, 0.3511535)}


@pytest.mark.parametrize("kn", sorted(KNOWN))
def test_wilson_interval_matches_known_values(kn):
    lo, hi = E.wilson_interval(*kn)
    assert (lo, hi) == pytest.approx(KNOWN[kn], abs=1e-7)


def test_wilson_interval_of_none_of_n_has_the_closed_form_upper_end():
    z = 1.959963984540054
    for n in (1, 5, 200, 10_000):
        lo, hi = E.wilson_interval(0, n)
        assert lo == 0.0 and hi == pytest.approx(z * z / (n + z * z), rel=1e-12)


def test_wilson_interval_agrees_with_scipy_where_it_is_installed():
    stats = pytest.importorskip("scipy.stats")
    for k, n in [(0, 1), (1, 1), (3, 7), (50, 200), (199, 200), (123, 1000)]:
        for conf in (0.9, 0.95, 0.99):
            ci = stats.binomtest(k, n).proportion_ci(conf, method="wilson")
            assert E.wilson_interval(k, n, conf) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_interval_holds_the_estimate_and_narrows_with_more_trials():
    for k, n in [(1, 10), (5, 10), (9, 10)]:
        lo, hi = E.wilson_interval(k, n)
        lo10, hi10 = E.wilson_interval(10 * k, 10 * n)
        assert lo < k / n < hi and lo < lo10 < k / n < hi10 < hi
        lo99, hi99 = E.wilson_interval(k, n, 0.99)
        assert lo99 < lo and hi < hi99


@pytest.mark.parametrize("k, n, conf", [(-1, 10, 0.95), (11, 10, 0.95), (0, 0, 0.95), (1, 2, 1.0), (1, 2, 0.0)])
def test_wilson_interval_rejects_bad_input(k, n, conf):
    with pytest.raises(ValueError):
        E.wilson_interval(k, n, conf)


def test_summary_counts_collisions_per_point():
    outs = [E.VariantOutcome(2, 100.0, 0.0, i, i < 3, i < 2, 0.0 if i < 3 else 1.0 + i) for i in range(10)]
    outs += [E.VariantOutcome(3, 100.0, 0.0, i, False, False, 2.0) for i in range(10)]
    r2, r3 = E.summarise(outs)
    assert (r2.scheme, r2.variants, r2.collisions, r2.pedestrian_collisions, r2.p_collision) == (2, 10, 3, 2, 0.3)
    assert (r2.ci_lo, r2.ci_hi) == pytest.approx(E.wilson_interval(3, 10), abs=1e-4)
    assert (r3.collisions, r3.p_collision, r3.ci_lo) == (0, 0.0, 0.0) and r3.min_gap_ped_median_m == 2.0


@pytest.mark.parametrize("b, c, p", [(0, 0, 1.0), (4, 0, 0.125), (0, 16, 2 / 2**16), (6, 18, 0.0226558),
                                     (10, 10, 1.0), (1, 2, 1.0)])
def test_mcnemar_exact_p_matches_known_values(b, c, p):
    assert E.mcnemar_exact_p(b, c) == pytest.approx(p, rel=1e-5)
    assert E.mcnemar_exact_p(c, b) == E.mcnemar_exact_p(b, c)


def test_summary_pairs_each_point_with_scheme1_on_the_same_variants():
    s1 = [E.VariantOutcome(1, 0.0, 0.0, i, i < 5, i < 5, 0.0) for i in range(10)]  # variants 0-4 collide
    s3 = [E.VariantOutcome(3, 0.0, 0.0, i, i in (0, 7), False, 1.0) for i in range(10)]  # 0 and 7 collide
    r1, r3 = E.summarise(s1 + s3)
    assert (r1.saved_vs_scheme1, r1.lost_vs_scheme1, r1.mcnemar_p) == (0, 0, 1.0)
    assert (r3.saved_vs_scheme1, r3.lost_vs_scheme1) == (4, 1)  # 1-4 saved, 7 lost
    assert r3.mcnemar_p == 0.375  # binomial test of 1 in 5 at 1/2, two-sided


# ----------------------------------------------------------------------------- the variants
def test_variants_are_reproducible_and_within_their_ranges():
    a, b = E.draw_variants(50, 3), E.draw_variants(50, 3)
    assert a == b and a != E.draw_variants(50, 4)
    assert [v.index for v in a] == list(range(50)) and len({v.seed for v in a}) == 50
    for v in a:
        assert E.ICV_SPEED_RANGE_MPS[0] <= v.icv_speed_mps <= E.ICV_SPEED_RANGE_MPS[1]
        assert E.PED_SHIFT_RANGE_S[0] <= v.ped_shift_s <= E.PED_SHIFT_RANGE_S[1]
        assert E.PED_SPEED_RANGE[0] <= v.ped_speed_factor <= E.PED_SPEED_RANGE[1]
    with pytest.raises(ConfigError):
        E.draw_variants(0, 1)
    with pytest.raises(ConfigError):
        E.draw_variants(5, 1, icv_speed=(9.0, 6.0))
    with pytest.raises(ConfigError):
        E.draw_variants(5, 1, ped_speed=(0.0, 1.0))


@pytest.mark.parametrize("speed, shift, factor", [(8.0, 0.0, 1.0), (6.0, 0.5, 0.8), (10.0, -0.75, 1.25)])
def test_variant_times_the_pedestrian_by_its_shift_and_speeds_them_up_by_its_factor(speed, shift, factor):
    """In the base file the pedestrian reaches the middle of the ICV's lane when the ICV's front
    would reach their path (30 m at 8 m/s: 3.75 s); a variant moves that moment by its shift alone
    and their speed there by its factor."""
    d = E.arrival_distance_m(BASE)
    base_ped = next(a for a in parse_scenario(E.point_table(BASE, 1, 8.0)).actors if a.id == E.PEDESTRIAN_ID)
    mid = base_ped.state_at(d / 8.0)
    sc = parse_scenario(E.variant_table(BASE, 2, E.Variant(0, speed, shift, factor, 1)))
    ped = next(a for a in sc.actors if a.id == E.PEDESTRIAN_ID)
    at = ped.state_at(d / speed + shift)
    assert (at.x, at.y) == pytest.approx((mid.x, mid.y), abs=1e-6)
    assert at.speed == pytest.approx(factor * mid.speed)
    assert ped.state_at(0.0).speed == 0.0  # still standing at t0
    assert sc.icvs[0].speed_mps == speed and sc.duration_s >= d / speed + shift + E.TAIL_S - 1e-9


def test_a_variant_on_a_collision_course_without_the_cloud_collides():
    # scheme 1 at 10 m/s, the pedestrian exactly on the collision course: hidden until too late
    hit = E.run_variant(BASE, 1, E.Variant(0, 10.0, 0.0, 1.0, 7))
    assert hit.collided and hit.collided_pedestrian and hit.min_gap_pedestrian_m == 0.0
    # and well below the max safe speed the same variant is safe
    slow = E.run_variant(BASE, 1, E.Variant(1, 6.0, 0.0, 1.0, 7))
    assert not slow.collided and slow.min_gap_pedestrian_m > 0.0


# ----------------------------------------------------------------------------- the command
def test_tiny_run_writes_the_table_and_csvs(tmp_path, capsys):
    out = tmp_path / "cp"
    # two variants a scheme (six runs): the table, the CSVs and their counts are what is checked, not a rate
    assert E.main(["collision-probability", "--variants", "2", "--latencies", "0", "--losses", "0",
                   "--icv-speed", "9.5,10", "--ped-shift", "0,0", "--ped-speed", "1,1", "--out", str(out)]) == 0
    with open(out / "collision_probability.csv", newline="") as fh:
        rows = {int(r["scheme"]): r for r in csv.DictReader(fh)}
    assert set(rows) == {1, 2, 3} and all(r["variants"] == "2" for r in rows.values())
    with open(out / "variants.csv", newline="") as fh:
        runs = list(csv.DictReader(fh))
    assert len(runs) == 6
    for s, r in rows.items():  # the summary counts the runs
        k = sum(x["collided"] == "True" for x in runs if int(x["scheme"]) == s)
        assert int(r["collisions"]) == k
        assert (float(r["ci_lo"]), float(r["ci_hi"])) == pytest.approx(E.wilson_interval(k, 2), abs=1e-4)
    assert rows[1]["collisions"] == "2"  # 9.5-10 m/s on the collision course: scheme 1 hits every time
    table = (out / "table.md").read_text()
    assert "| 1 | onboard sensing only | any |" in table and "Wilson" in table
    # Wilson's 95 % interval of 2 of 2 is [2 / (2 + 1.96^2), 1]
    assert "100.0 % [34.2, 100.0]" in table and table in capsys.readouterr().out
    # the table again from the run's folder, without running anything
    (out / "table.md").unlink()
    assert E.main(["collision-probability", "--table-from", str(out)]) == 0
    assert (out / "table.md").read_text() == table


def test_table_from_a_folder_that_is_not_a_run_is_one_line_error(tmp_path, capsys):
    assert E.main(["collision-probability", "--table-from", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Error: --table-from") and err.count("\n") == 1


@pytest.mark.parametrize("argv, word", [
    (["--variants", "0"], "--variants"),
    (["--icv-speed", "5"], "--icv-speed"),
    (["--ped-shift", "1,0"], "--ped-shift"),
    (["--losses", "2"], "--losses"),
    (["--latencies", "a,b"], "--latencies"),
    (["--confidence", "1.5"], "--confidence"),
    (["--ped-shift=-5,0"], "start before t=0"),
])
def test_bad_arguments_are_one_line_errors(argv, word, capsys, tmp_path):
    assert E.main(["collision-probability", "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Error:") and word in err and err.count("\n") == 1
