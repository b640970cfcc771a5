"""The chain is undone with the parameters in force at each sample: PX4 changes its gyro offsets itself."""

from __future__ import annotations

import numpy as np

from mavcal.params import px4
from mavcal.samples import Series
from mavcal.service.fitting import to_raw
from tests.params.conftest import px4_defaults


def test_an_offset_the_firmware_saved_mid_phase_is_undone_from_the_sample_after_its_announcement():
    params = px4_defaults()
    params["CAL_GYRO0_ID"] = 2752772  # a board's SPI gyro: no simulated FIFO step
    raw = np.tile([0.02, -0.01, 0.005], (10, 1))
    t_host = 100.0 + 0.01 * np.arange(10)
    before = px4.chain(params, "gyro", 0).apply(raw[:6])
    learned = {**params, "CAL_GYRO0_XOFF": 0.02}
    after = px4.chain(learned, "gyro", 0).apply(raw[6:])
    series = Series("gyro", 0, "SCALED_IMU", t_host - 100.0, t_host, np.vstack([before, after]))
    changes = [(100.055, "CAL_GYRO0_XOFF", 0.02), (100.055, "NOT_A_PARAMETER", 1.0)]
    np.testing.assert_allclose(to_raw(series, "px4", params, changes).xyz, raw, atol=1e-15)
    assert not np.allclose(to_raw(series, "px4", params).xyz, raw)  # the change matters
