"""Carrier-phase arcs and cycle slips (fgnav.gnssobs.arcs).

Synthetic satellites: a range ramp, an ionosphere that grows toward the ends of the pass, white noise on code
and phase, slips (dN1, dN2) injected without any loss-of-lock flag; the segmentation must put each break at
the injected epoch and find none on clean series. GRACE-B's real day (../shared/data) checks the counts
against what the file holds: 537 loss-of-lock flags (21 at a satellite's first row), 197 gaps of two missing
epochs, a few tens of slips only the phase combinations see.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fgnav.errors import FgnavInputError
from fgnav.gnss.corrections import F_L1, F_L2, LAMBDA_L1, LAMBDA_L2
from fgnav.gnssobs.arcs import ArcOptions, segment_arcs
from fgnav.runlog import ObsLog, ObsSpec

GRACE_B = Path("leo") / "grace_b_2010-07-27" / "GRCB2080.10D"   # under the shared data folder (conftest)
GAMMA = (F_L1 / F_L2) ** 2
SPEC = ObsSpec(antenna_offset_b=np.zeros(3), attitude_model="lvlh", time_tags="gps", interval_s=10.0)


def _pass(rng, n, slips=(), code_m=0.3, phase_m=0.002):
    """One satellite's pass of n 10-s epochs: L1, L2 (cycles), P1, P2 (m); slips = [(epoch, dN1, dN2)]."""
    t = 10.0 * np.arange(n)
    u = (t - t[-1] / 2) / (t[-1] / 2)                              # -1 at rise, +1 at set
    rho = 2.2e7 - 3.0e3 * t + 1.2 * t**2
    iono_l1 = 1.5 + 6.0 * u**2                                    # m on L1, grows at low elevation
    n1 = np.full(n, 1.0e6)
    n2 = np.full(n, -2.0e5)
    for k, d1, d2 in slips:
        n1[k:] += d1
        n2[k:] += d2
    noise = lambda s: s * rng.standard_normal(n)  # noqa: E731
    l1 = (rho - iono_l1 + noise(phase_m)) / LAMBDA_L1 + n1
    l2 = (rho - GAMMA * iono_l1 + noise(phase_m)) / LAMBDA_L2 + n2
    return t, l1, l2, rho + iono_l1 + noise(code_m), rho + GAMMA * iono_l1 + noise(code_m)


def _obs(passes: dict[int, tuple], codes=("L1", "L2", "P1", "P2")) -> ObsLog:
    """ObsLog of satellite passes {prn: (t, L1, L2, P1, P2)}, rows sorted by time then PRN."""
    t = np.concatenate([p[0] for p in passes.values()])
    prn = np.concatenate([np.full(p[0].size, k) for k, p in passes.items()])
    order = np.lexsort((prn, t))
    values = {c: np.concatenate([p[i + 1] for p in passes.values()])[order] for i, c in enumerate(codes)}
    return ObsLog(t=t[order], t_tag=t[order], system=np.full(t.size, ord("G"), np.uint8), prn=prn[order],
                  values=values, spec=SPEC, lli={c: np.zeros(t.size, np.int8) for c in codes})


# (dN1, dN2) -> the test that must see it: GF moves by lambda1 dN1 - lambda2 dN2, MW by dN1 - dN2 cycles.
GF_SLIPS = [(1, 0), (0, 1), (1, 1), (2, 2), (-3, 2), (4, 4), (-1, -1), (3, 1)]
MW_SLIPS = [(9, 7), (77, 60), (-9, -7), (14, 11)]


@pytest.mark.parametrize("seed", range(4))
def test_injected_slips_are_found_at_their_epoch_and_by_the_right_test(seed):
    """Code 0.3 m, phase 2 mm per frequency: every slip with |GF jump| >= 5 cm (here >= 5.4 cm) or at least two
    wide-lane cycles (here >= 2) breaks exactly at its epoch, and nothing else breaks."""
    rng = np.random.default_rng(seed)
    slips = GF_SLIPS + MW_SLIPS
    epochs = rng.integers(40, 260, len(slips))
    obs = _obs({prn: _pass(rng, 300, [(int(k), *s)]) for prn, (k, s) in enumerate(zip(epochs, slips, strict=True),
                                                                                   start=1)})
    seg = segment_arcs(obs)
    assert seg.counts() == {"lli": 0, "gap": 0, "gf": len(GF_SLIPS), "mw": len(MW_SLIPS)}
    for prn, (k, s) in enumerate(zip(epochs, slips, strict=True), start=1):
        hit = seg.slip_prn == prn
        assert seg.slip_t[hit].tolist() == [10.0 * k], f"slip {s} at epoch {k}"
        assert seg.slip_reason[hit][0] == ("gf" if s in GF_SLIPS else "mw")
    assert seg.n_arcs == 2 * len(slips) and np.all(seg.arc >= 0)
    first = obs.prn == 1
    assert np.unique(seg.arc[first]).size == 2


def test_one_wide_lane_cycle_is_found_where_the_code_is_as_quiet_as_grace_b():
    """(5, 4): 2.5 cm of GF (below the 3 cm floor) and one wide-lane cycle. GRACE-B's MW scatter, 0.12 cycles,
    is 0.15 m code; at that noise the confirmed MW test finds it on every pass."""
    rng = np.random.default_rng(7)
    passes = {prn: _pass(rng, 300, [(100 + 5 * prn, 5, 4)], code_m=0.15) for prn in range(1, 21)}
    seg = segment_arcs(_obs(passes))
    assert sum(seg.counts().values()) == 20 and seg.counts()["mw"] >= 15   # GF sees it where noise adds
    np.testing.assert_array_equal(seg.slip_t, [10.0 * (100 + 5 * p) for p in seg.slip_prn])


@pytest.mark.parametrize("code_m, phase_m", [(0.3, 0.002), (0.5, 0.003), (1.0, 0.003)])
def test_clean_passes_give_no_false_break(code_m, phase_m):
    """30 passes of 1000 epochs (30 000 rows) without a slip: no GF or MW break (measured: none at any of the
    three noise levels; the MW threshold follows the scatter, 4 x 0.82 cycles for 1 m code)."""
    rng = np.random.default_rng(11)
    seg = segment_arcs(_obs({prn: _pass(rng, 1000, code_m=code_m, phase_m=phase_m) for prn in range(1, 31)}))
    assert seg.counts() == {"lli": 0, "gap": 0, "gf": 0, "mw": 0}
    assert seg.n_arcs == 30 and list(seg.arc_start_reason) == ["first"] * 30


def test_loss_of_lock_and_gaps_break_arcs_in_their_order_of_precedence():
    rng = np.random.default_rng(3)
    t, l1, l2, p1, p2 = _pass(rng, 200)
    keep = np.ones(200, bool)
    keep[[120, 121]] = False                                      # two epochs missing: 30 s between rows
    keep[160] = False                                             # gap with a flag on the row after it
    obs = _obs({5: tuple(a[keep] for a in (t, l1, l2, p1, p2))})
    lli = {c: np.zeros(len(obs), np.int8) for c in obs.values}
    lli["L2"][np.flatnonzero(obs.t == 500.0)] = 1                 # loss of lock on L2 only
    lli["L1"][np.flatnonzero(obs.t == 1610.0)] = 5                # bit 0 set among others
    lli["L1"][np.flatnonzero(obs.t == 700.0)] = 4                 # bit 2 only: not a loss of lock
    obs = replace(obs, lli=lli)
    seg = segment_arcs(obs)
    assert seg.slip_t.tolist() == [500.0, 1220.0, 1610.0]
    assert seg.slip_reason.tolist() == ["lli", "gap", "lli"]
    assert seg.arc_start_reason.tolist() == ["first", "lli", "gap", "lli"]
    assert seg.counts() == {"lli": 2, "gap": 1, "gf": 0, "mw": 0}
    assert seg.arc[obs.t == 490.0][0] != seg.arc[obs.t == 500.0][0]
    without = segment_arcs(obs, replace(ArcOptions(), use_lli=False))
    assert without.slip_reason.tolist() == ["gap", "gap"]
    wide = segment_arcs(obs, replace(ArcOptions(), max_gap_s=35.0, use_lli=False))
    assert wide.n_arcs == 1 and np.all(wide.arc == 0)


def test_short_arcs_and_unusable_rows_get_no_arc():
    rng = np.random.default_rng(4)
    t, l1, l2, p1, p2 = _pass(rng, 100)
    keep = np.ones(100, bool)
    keep[[50, 56]] = False                                        # rows 51..55: an arc of 5 rows
    passes = {3: tuple(a[keep] for a in (t, l1, l2, p1, p2)), 4: _pass(rng, 100)}
    obs = _obs(passes)
    values = {c: v.copy() for c, v in obs.values.items()}
    p2_missing = (obs.prn == 4) & (obs.t == 300.0)
    values["P2"][p2_missing] = np.nan
    system = obs.system.copy()
    glonass = (obs.prn == 4) & (obs.t == 600.0)
    system[glonass] = ord("R")
    obs = replace(obs, values=values, system=system)
    seg = segment_arcs(obs)
    short = (obs.prn == 3) & (obs.t > 500.0) & (obs.t < 560.0)
    assert short.sum() == 5 and np.all(seg.arc[short] == -1)
    assert seg.arc[p2_missing][0] == -1 and seg.arc[glonass][0] == -1
    assert np.isnan(seg.mw_cycles[p2_missing][0]) and np.isnan(seg.gf_m[glonass][0])
    assert seg.slip_t[seg.slip_prn == 3].tolist() == [510.0, 570.0]  # breaks of the short arc still listed
    # PRN 4's two unusable rows open 20-s holes in its record: three arcs
    assert seg.n_arcs == 2 + 3 and seg.arc_prn.tolist() == [3, 3, 4, 4, 4]
    assert seg.arc_start_reason.tolist() == ["first", "gap", "first", "gap", "gap"]
    assert np.all(seg.arc[(obs.prn == 3) & ~short] >= 0)
    assert len(set(seg.arc[seg.arc >= 0])) == seg.n_arcs
    longer = segment_arcs(obs, replace(ArcOptions(), min_arc_epochs=5))
    assert longer.n_arcs == 6 and np.all(longer.arc[short] == longer.arc[short][0]) and longer.arc[short][0] >= 0


def test_rinex_3_codes_give_the_same_arcs():
    rng = np.random.default_rng(5)
    passes = {7: _pass(rng, 200, [(80, 1, 0)]), 9: _pass(rng, 200, [(120, 9, 7)])}
    rinex2 = segment_arcs(_obs(passes))
    rinex3 = segment_arcs(_obs(passes, codes=("L1C", "L2W", "C1W", "C2W")))
    np.testing.assert_array_equal(rinex3.arc, rinex2.arc)
    assert rinex3.slip_reason.tolist() == rinex2.slip_reason.tolist() == ["gf", "mw"]


@pytest.mark.parametrize("field, value, message", [
    ("max_gap_s", -1.0, r"\[arcs\] max_gap_s = -1.0: expected > 0"),
    ("gf_threshold_m", 0.0, r"\[arcs\] gf_threshold_m = 0.0"),
    ("mw_threshold_cycles", float("nan"), r"\[arcs\] mw_threshold_cycles = nan"),
    ("mw_sigma_factor", -2.0, r"\[arcs\] mw_sigma_factor = -2.0"),
    ("gf_window", 2.5, r"\[arcs\] gf_window = 2.5: expected a whole number"),
    ("gf_degree", 4, r"\[arcs\] gf_degree = 4: expected below gf_window = 4"),
    ("min_arc_epochs", 0, r"\[arcs\] min_arc_epochs = 0"),
    ("use_lli", "yes", r"\[arcs\] use_lli = 'yes'"),
])
def test_bad_options_name_the_field_and_value(field, value, message):
    with pytest.raises(FgnavInputError, match=message):
        ArcOptions(**{field: value})


# ------------------------------------------------------------------------------------------- GRACE-B


@pytest.fixture(scope="module")
def grace_b(shared_data):
    if not (shared_data / GRACE_B).is_file():
        pytest.skip("shared GRACE-B data absent")
    from fgnav.gnss.rinex_obs import read_rinex_obs

    rinex = read_rinex_obs(shared_data / GRACE_B)
    assert rinex.header["time_system"] in (None, "GPS")
    return ObsLog(t=rinex.t_tag.astype(float), t_tag=rinex.t_tag, system=rinex.system,
                  prn=rinex.prn.astype(np.int64), values=rinex.values, lli=rinex.lli, ssi=rinex.ssi, spec=SPEC)


def test_grace_b_breaks_match_the_file(grace_b):
    """537 loss-of-lock flags, of which 21 on a satellite's first row; with max_gap_s = 15 s every missing epoch
    breaks: 197 gaps of 30 s (37 of them flagged) and 17 longer unflagged ones; the phase tests find the slips
    the receiver did not flag (a few tens; the file's day holds about 25 that only a geometry-free test sees)."""
    obs = grace_b
    flagged = ((obs.lli["L1"] | obs.lli["L2"]) & 1) != 0
    assert flagged.sum() == 537
    seg = segment_arcs(obs)
    counts = seg.counts()
    print(f"GRACE-B arcs: {counts}, {seg.n_arcs} arcs, {np.count_nonzero(seg.arc < 0)} rows without an arc")
    first_rows = np.array([np.flatnonzero(obs.prn == p)[0] for p in np.unique(obs.prn)])
    assert counts["lli"] == 537 - flagged[first_rows].sum() == 516
    assert counts["gap"] == 197 - 37 + 17
    assert 25 <= counts["gf"] <= 150 and 10 <= counts["mw"] <= 120
    assert np.unique(seg.arc_prn).size == 30
    # every break lies on a row of its satellite, and the LLI breaks are exactly the flagged rows
    lli_rows = {(p, t) for p, t in zip(obs.prn[flagged], obs.t[flagged], strict=True)}
    lli_breaks = {(p, t) for p, t, r in zip(seg.slip_prn, seg.slip_t, seg.slip_reason, strict=True) if r == "lli"}
    assert lli_breaks <= lli_rows and len(lli_rows - lli_breaks) == 21
    ignoring = segment_arcs(obs, replace(ArcOptions(), use_lli=False))
    assert ignoring.counts()["lli"] == 0 and ignoring.counts()["gap"] == 197 + 17 + 479
