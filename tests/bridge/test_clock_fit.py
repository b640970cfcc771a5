"""Clock mapping on synthetic stamps with a known offset, rate (speed-up x drift), latency and jitter."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.errors import LinkError
from mavcal.mavlink_bridge import fit_clock

OFFSET, RATE, LATENCY = 1234.5, 10.0 * (1 + 80e-6), 0.002


def _stream(rng, n=4000, span=20.0, jitter=0.003):
    sent = np.sort(rng.uniform(100.0, 100.0 + span, n))  # host instants the FC stamped
    t_fc = OFFSET + RATE * sent
    t_host = sent + LATENCY + rng.uniform(0, jitter, n)
    return sent, t_fc, t_host


def test_noise_free_stamps_recover_the_line_exactly():
    sent = np.linspace(0, 10, 2001)
    clock = fit_clock(OFFSET + RATE * sent, sent + LATENCY)
    assert clock.rate == pytest.approx(RATE, rel=1e-12)
    assert clock.host_to_fc(0.0) == pytest.approx(OFFSET - RATE * LATENCY, abs=1e-9)


def test_stream_envelope_recovers_rate_and_minimum_delay_offset():
    rng = np.random.default_rng(3)
    _, t_fc, t_host = _stream(rng)
    clock = fit_clock(t_fc, t_host)
    assert clock.drift == pytest.approx(RATE - 1, rel=1e-6)
    # without TIMESYNC the fixed latency is indistinguishable from an offset: host instants are off by it
    assert clock.fc_to_host(OFFSET + RATE * 110.0) == pytest.approx(110.0 + LATENCY, abs=2e-4)
    assert clock.source == "stream"


def test_timesync_round_trips_fix_the_offset_and_measure_the_latency():
    rng = np.random.default_rng(4)
    _, t_fc, t_host = _stream(rng)
    sent = np.linspace(100.0, 120.0, 40)
    rtt = 2 * LATENCY + rng.uniform(0, 0.003, 40)
    mid = sent + rtt / 2
    clock = fit_clock(t_fc, t_host, mid, OFFSET + RATE * mid, rtt)
    assert clock.fc_to_host(OFFSET + RATE * 110.0) == pytest.approx(110.0, abs=1e-3)
    assert clock.latency == pytest.approx(LATENCY + 0.0015, abs=6e-4)  # mean delay incl. jitter
    assert clock.source == "timesync"


def test_many_samples_are_thinned_without_losing_precision():
    rng = np.random.default_rng(5)
    _, t_fc, t_host = _stream(rng, n=60000, span=300.0)
    clock = fit_clock(t_fc, t_host)
    assert clock.rate == pytest.approx(RATE, rel=1e-7)


def test_too_little_data_is_a_clear_error():
    with pytest.raises(LinkError, match="clock mapping"):
        fit_clock(np.array([1.0]), np.array([1.0]))
    with pytest.raises(LinkError, match="clock mapping"):
        fit_clock(np.array([1.0, 1.0]), np.array([1.0, 2.0]))
