"""Clock mapping on synthetic stamps with a known offset, rate (speed-up x drift), latency and jitter."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.errors import LinkError
from mavcal.mavlink_bridge import fit_clock

OFFSET, RATE, LATENCY = 1234.5, 10.0 * (1 + 80e-6), 0.002


def _stream(rng, n=4000, span=20.0, jitter=0.003):
    sent = np.sort(rng.uniform(100.0, 100.0 + span, n))  # host instants the FC stamped
    t_fc = OFFSET + RATE * sent
    t_host = sent + LATENCY + rng.uniform(0, jitter, n)
    return sent, t_fc, t_host


def _round_trips(rng, n=40, start=100.0, span=20.0, jitter=0.003):
    """TIMESYNC: sent at s, stamped by the FC on arrival, answered back; jitter on both legs."""
    sent = np.linspace(start, start + span, n)
    there, back = rng.uniform(0, jitter, n), rng.uniform(0, jitter, n)
    stamped = sent + LATENCY + there
    rtt = 2 * LATENCY + there + back
    return sent + rtt / 2, OFFSET + RATE * stamped, rtt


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
    clock = fit_clock(t_fc, t_host, *_round_trips(rng))
    assert clock.fc_to_host(OFFSET + RATE * 110.0) == pytest.approx(110.0, abs=1e-3)
    assert clock.latency == pytest.approx(LATENCY + 0.0015, abs=6e-4)  # mean delay incl. jitter
    assert clock.source == "timesync+stream"  # the stream agrees with the round trips: its rate is kept


def test_a_growing_send_lag_is_not_taken_for_drift():
    rng = np.random.default_rng(6)
    sent, t_fc, t_host = _stream(rng)
    t_host = t_host + 0.01 * (sent - sent[0])  # a simulator falling behind by 1 %
    stream_only = fit_clock(t_fc, t_host)
    assert abs(stream_only.rate / RATE - 1) > 5e-3
    clock = fit_clock(t_fc, t_host, *_round_trips(rng, n=60))
    assert clock.source == "timesync"
    assert clock.rate == pytest.approx(RATE, rel=2e-4)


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


@settings(max_examples=40, deadline=None)
@given(
    offset=st.floats(-1e4, 1e4),
    rate=st.floats(0.5, 20.0),
    latency=st.floats(0.0, 0.05),
    jitter=st.floats(0.0, 0.01),
    seed=st.integers(0, 2**16),
)
def test_the_envelope_finds_the_zero_delay_line_whatever_the_clock(offset, rate, latency, jitter, seed):
    """Law: delays >= latency, often near it, so the envelope sits on the latency line."""
    rng = np.random.default_rng(seed)
    sent = np.sort(rng.uniform(0.0, 10.0, 2000))
    clock = fit_clock(offset + rate * sent, sent + latency + rng.uniform(0, jitter, len(sent)))
    assert clock.rate == pytest.approx(rate, rel=jitter / 10.0 * 0.01 + 1e-9)
    host = clock.fc_to_host(offset + rate * np.array([0.0, 5.0, 10.0]))
    np.testing.assert_allclose(host, latency + np.array([0.0, 5.0, 10.0]), atol=jitter * 0.01 + 1e-7)
