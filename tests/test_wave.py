"""Wave-variable channel (equ:wv, equ:wvdelay, equ:wvdecode) and its energy balance."""

import math
from collections import deque

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wavedrive.common.wave import WaveChannel

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)


@given(k=st.floats(min_value=1e-4, max_value=1e3), x=finite, y=finite)
def test_encode_decode_round_trip(k, x, y):
    ch = WaveChannel(k)
    u, w = ch.encode(x, y)
    x2, y2 = ch.decode(u, w)
    assert x2 == pytest.approx(x, rel=1e-9, abs=1e-6)
    assert y2 == pytest.approx(y, rel=1e-9, abs=1e-6)


@given(k=st.floats(min_value=1e-3, max_value=1e2), x=finite, y=finite)
def test_leader_and_follower_agree_with_the_paper_definitions(k, x, y):
    ch = WaveChannel(k, dt=0.0)
    u, w = ch.encode(x, y)
    # leader: knowing x and w, recovers u and y
    u_l, y_l = ch.leader(x, w)
    assert u_l == pytest.approx(u, rel=1e-9, abs=1e-6)
    assert y_l == pytest.approx(y, rel=1e-9, abs=1e-6)
    # follower: knowing u and y, recovers x and w (the algebraic loop in closed form)
    x_f, w_f = ch.follower(u, y)
    assert x_f == pytest.approx(x, rel=1e-9, abs=1e-6)
    assert w_f == pytest.approx(w, rel=1e-9, abs=1e-6)


def run_channel(k, xs, ys, n1, n2, dt=0.02):
    """Leader command xs[i], follower output ys[i]; forward delay n1 and backward n2 samples."""
    ch = WaveChannel(k, dt)
    fwd = deque([0.0] * n1)
    back = deque([0.0] * n2)
    w_l = 0.0
    stored = []
    for x, y in zip(xs, ys):
        u_l, _ = ch.leader(x, w_l)
        fwd.append(u_l)
        u_f = fwd.popleft()
        _, w_f = ch.follower(u_f, y)
        back.append(w_f)
        w_l = back.popleft()
        stored.append(ch.stored)
    return ch, stored


@settings(max_examples=200, deadline=None)
@given(
    k=st.floats(min_value=1e-3, max_value=1e2),
    n1=st.integers(min_value=0, max_value=30),
    n2=st.integers(min_value=0, max_value=30),
    sig=st.lists(st.tuples(finite, finite), min_size=1, max_size=200),
)
def test_channel_stores_nonnegative_energy_for_any_signals_and_constant_delay(k, n1, n2, sig):
    xs, ys = zip(*sig)
    ch, stored = run_channel(k, xs, ys, n1, n2)
    scale = sum(x * x * k + y * y / k for x, y in sig) * 0.02 + 1.0
    assert min(stored) >= -1e-9 * scale


def test_stored_energy_equals_the_waves_in_flight():
    k, n1, n2 = 0.5, 3, 5
    xs = [math.sin(0.1 * i) for i in range(100)]
    ys = [math.cos(0.07 * i) for i in range(100)]
    ch = WaveChannel(k, 0.02)
    fwd, back = deque([0.0] * n1), deque([0.0] * n2)
    w_l = 0.0
    for x, y in zip(xs, ys):
        u_l, _ = ch.leader(x, w_l)
        fwd.append(u_l)
        _, w_f = ch.follower(fwd.popleft(), y)
        back.append(w_f)
        w_l = back.popleft()
    # the last w_l has been received but not yet used by the leader: it is still in flight
    in_flight = 0.5 * 0.02 * (sum(u * u for u in fwd) + sum(w * w for w in back) + w_l * w_l)
    assert ch.stored == pytest.approx(in_flight, rel=1e-9)


def test_zero_delay_is_transparent_on_average():
    """Two ideal sources (a fixed command, a fixed output) reflect every wave: the
    sampled loop rings at the Nyquist frequency around the transparent values."""
    ch = WaveChannel(0.01, 0.02)
    w_l = 0.0
    xs, ys = [], []
    for _ in range(200):
        u_l, y_l = ch.leader(100.0, w_l)
        x_f, w_l = ch.follower(u_l, 3.0)
        xs.append(x_f)
        ys.append(y_l)
    assert (xs[-1] + xs[-2]) / 2 == pytest.approx(100.0)
    assert (ys[-1] + ys[-2]) / 2 == pytest.approx(3.0)


@pytest.mark.parametrize("k", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_impedance_is_rejected(k):
    with pytest.raises(ValueError, match="impedance"):
        WaveChannel(k)
