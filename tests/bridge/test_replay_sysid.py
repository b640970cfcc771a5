"""A recording with two autopilots (two FCs on one link): the replay fits the chosen one, or refuses to
guess (it used to fit whichever heartbeat came first, exit 0)."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.errors import InputError
from mavcal.mavlink_bridge import replay
from mavcal.mavlink_bridge._mav import mavutil


def _two_autopilots(path) -> None:
    links = {sysid: mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1) for sysid in (1, 2)}
    out, t = bytearray(), 1_700_000_000.0
    for i in range(200):
        for sysid, mav in links.items():
            t += 0.005
            if i % 50 == 0:
                msg = mavutil.mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)
            else:  # sysid 1 reads x = 100 mg-ish units, sysid 2 reads x = 200
                msg = mavutil.mavlink.MAVLink_raw_imu_message(i * 10_000, 100 * sysid, 0, 4096, 0, 0, 0, 0, 0, 0, 0, 25)
            out += int(t * 1e6).to_bytes(8, "big") + msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256  # pack() alone does not count (send() does)
    path.write_bytes(bytes(out))


def test_two_autopilots_in_one_tlog_need_a_sysid_and_the_chosen_one_is_fitted(tmp_path):
    tlog = tmp_path / "calibration.tlog"
    _two_autopilots(tlog)
    with pytest.raises(InputError, match=r"calibration.tlog: autopilots with sysids 1, 2 in one recording"):
        replay(tlog)
    for sysid in (1, 2):
        rep = replay(tlog, sysid=sysid)
        assert rep.target == (sysid, 1)
        raw = rep.series("acc", 0)
        assert len(raw) == 196 and np.ptp(raw.xyz[:, 0]) == 0  # one vehicle's samples only
    first, second = replay(tlog, sysid=1).series("acc", 0), replay(tlog, sysid=2).series("acc", 0)
    assert np.allclose(second.xyz[:, 0], 2 * first.xyz[:, 0])
    with pytest.raises(InputError, match=r"no autopilot heartbeat with sysid 3 .*\(autopilot sysids: 1, 2\)"):
        replay(tlog, sysid=3)
