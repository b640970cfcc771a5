"""Before and after maneuvers are paired by plan order and class, not by index (service.verification)."""

from __future__ import annotations

from mavcal.service.verification import pair_maneuvers


def _plan(amplitudes: list[tuple[str, float]]) -> list[dict]:
    return [{"axis": axis, "amplitude_deg": amp, "name": f"{axis} {amp:+.0f} deg"} for axis, amp in amplitudes]


VERIFY = [(axis, amp) for _ in range(2) for axis in ("roll", "pitch", "yaw") for amp in (15.0, 30.0, -30.0)]


def test_the_same_plan_pairs_one_to_one_whatever_the_amplitudes_read():
    after = [(axis, amp + 0.97) for axis, amp in VERIFY]  # "yaw +31" in one phase, "yaw +30" in the other
    assert pair_maneuvers(_plan(VERIFY), _plan(after)) == [(k, k) for k in range(18)]


def test_a_split_excursion_in_one_phase_leaves_the_others_paired_with_their_own():
    # seen on the bench under load: the after phase's rig log lost 1-2 s and pitch -30 #1 read as -12 then -30
    after = VERIFY[:5] + [("pitch", -12.0)] + VERIFY[5:]
    pairs = pair_maneuvers(_plan(VERIFY), _plan(after))
    assert (None, 5) in pairs and len(pairs) == 19
    paired = [(i, j) for i, j in pairs if i is not None and j is not None]
    assert paired == [(k, k) for k in range(5)] + [(k, k + 1) for k in range(5, 18)]


def test_a_maneuver_missing_from_one_phase_is_kept_unpaired():
    after = VERIFY[:10] + VERIFY[11:]  # roll +30 #2 not seen after
    pairs = pair_maneuvers(_plan(VERIFY), _plan(after))
    assert (10, None) in pairs and sum(i is not None and j is not None for i, j in pairs) == 17
