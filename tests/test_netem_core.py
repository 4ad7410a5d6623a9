"""netem's pure core on a virtual clock: routing, FIFO, the shared link's queue, loss, control, seeding."""

import numpy as np
import pytest

from wavedrive.common.delay import parse_delay
from wavedrive.common.runtime import config
from wavedrive.netem.core import PolicyError, Scheduler, classify, policies_from_config
from wavedrive.netem.studies.live import parse_step

MS = 1_000_000


def sched(**netem) -> Scheduler:
    cfg = config.merge(config.Config(), {"netem": {"from_prefix": "in", "to_prefix": "out", **netem}})
    return Scheduler(policies_from_config(cfg.netem), "in", "out")


def test_keys_fall_under_their_direction_and_stream_class():
    assert classify("in/car1/op/fwd") == ("forward", "waves")
    assert classify("in/car1/veh/back") == ("backward", "waves")
    assert classify("in/car1/veh/camera") == ("backward", "camera")
    assert classify("in/car1/veh/state") == ("backward", "telemetry")
    assert classify("in/car1/op/event") == ("forward", "events")
    assert classify("in/car1/whatever") == ("forward", "telemetry")
    assert classify("in") == ("forward", "telemetry")


def test_stream_settings_override_direction_and_defaults():
    cfg = config.loads('[netem]\ndelay = "const:5"\n[netem.backward]\ndelay = "const:7"\norder = "independent"\n'
                       '[netem.backward.camera]\ndelay = "const:9"\n[netem.up]\nrate = "1mbit"\n')
    p = policies_from_config(cfg.netem)
    assert p["forward/waves"].delay.ms == 5 and p["forward/waves"].order == "fifo"
    assert p["backward/waves"].delay.ms == 7 and p["backward/waves"].order == "independent"
    assert p["backward/camera"].delay.ms == 9 and p["backward/camera"].order == "independent"
    # one link for the whole backward direction, none forward
    assert p["backward/camera"].link is p["backward/waves"].link and p["backward/waves"].link.rate_bps == 1e6
    assert p["forward/camera"].link is None


def test_bad_spec_names_the_config_key():
    cfg = config.loads('[netem.backward.events]\nloss = "bernoulli:1.5"\n')
    with pytest.raises(PolicyError, match=r"netem\.backward\.events\.loss"):
        policies_from_config(cfg.netem)


def test_constant_delay_and_prefix_swap():
    s = sched(delay="const:20")
    it = s.admit("in/car1/op/fwd", b"abc", 1000 * MS)
    assert it.out_key == "out/car1/op/fwd" and it.due_ns == 1020 * MS and it.payload == b"abc"
    assert s.pop_due(1019 * MS) == [] and s.pop_due(1020 * MS) == [it]


def test_idle_says_when_pop_due_would_return_nothing():
    s = sched(delay="const:20")
    assert s.idle(0)  # nothing held
    it = s.admit("in/car1/op/fwd", b"abc", 1000 * MS)
    assert s.idle(1019 * MS) and s.pop_due(1019 * MS) == []
    assert not s.idle(1020 * MS) and s.pop_due(1020 * MS) == [it] and s.idle(1020 * MS)
    # behind a link (a rate; made at the first sample) the link must be advanced: never idle then
    linked = sched(delay="const:0", up={"rate": "1mbit"})
    assert linked.idle(0)
    linked.admit("in/car1/veh/back", b"x" * 1000, 0)
    assert not linked.idle(0) and not linked.idle(10**12)


def test_fifo_never_overtakes_and_independent_does():
    n = 400
    for order, expect_reorder in (("fifo", False), ("independent", True)):
        s = sched(delay="uniform:0,40", order=order)
        for i in range(n):
            s.admit("in/c/op/fwd", bytes([i % 256]), i * 2 * MS)
        out = s.pop_due(10**12)
        seqs = [it.seq for it in out]
        assert (seqs != sorted(seqs)) == expect_reorder
        assert all(it.due_ns >= it.t_in_ns + it.drawn_ns for it in out)  # never earlier than drawn


def test_fifo_is_per_key():
    s = sched(delay="const:0")
    s.policies["forward/waves"].delay = parse_delay("const:100")
    a = s.admit("in/c/op/fwd", b"", 0)
    b = s.admit("in/c/op/input", b"", 1 * MS)  # another key, another policy: not held behind a
    assert b.due_ns == 1 * MS < a.due_ns


def test_the_link_delays_by_size_after_the_delay():
    s = sched(delay="const:10", up={"rate": "8mbit"})  # 1 MB/s
    items = [s.admit("in/c/veh/camera", b"x" * 50_000, 0) for _ in range(3)]
    assert s.pop_due(59 * MS) == [] and s.pop_due(200 * MS) == items
    assert [it.due_ns for it in items] == [60 * MS, 110 * MS, 160 * MS]  # at the link at 10 ms; 50 ms each on it
    assert [it.queue_ns for it in items] == [50 * MS, 100 * MS, 150 * MS]
    late = s.admit("in/c/veh/camera", b"x" * 1000, 500 * MS)  # the link is idle again by then
    assert s.pop_due(510 * MS) == [] and s.pop_due(511 * MS) == [late]
    assert late.due_ns == 500 * MS + 10 * MS + 1 * MS


def test_the_removed_bandwidth_cap_says_what_replaced_it():
    for text, key in (('[netem.backward.camera]\nbandwidth_bytes_s = 250000.0\n', "netem.backward.camera.bandwidth_bytes_s"),
                      ('[netem]\nbandwidth_bytes_s = 1e6\n', "netem.bandwidth_bytes_s")):
        with pytest.raises(PolicyError, match=key.replace(".", r"\.") + r" = .*removed.*\[netem\.up\] rate"):
            policies_from_config(config.loads(text).netem)
    assert policies_from_config(config.loads('[netem]\nbandwidth_bytes_s = 0.0\n').netem)  # the old default: unlimited


def test_loss_is_counted_per_policy():
    s = sched(delay="const:1", loss="bernoulli:0.3", seed=4)
    kept = sum(s.admit("in/c/op/event", b"", i) is not None for i in range(10_000))
    assert s.count.lost == 10_000 - kept and s.count.lost_by_policy == {"forward/events": s.count.lost}
    assert abs(s.count.lost / 10_000 - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 10_000)


def test_queue_limit_drops_and_counts():
    s = Scheduler({**policies_from_config(config.Config().netem)}, "wavedrive-netem/in", "wavedrive-netem/out", max_queue=5)
    out = [s.admit("wavedrive-netem/in/c/op/fwd", b"", 0) for _ in range(8)]
    assert sum(o is not None for o in out) == 5 and s.count.overflow == 3


def test_apply_is_all_or_nothing_and_filters():
    s = sched(delay="const:5")
    before = s.describe()
    with pytest.raises(PolicyError, match="uniform"):
        s.apply("", "", "uniform:9,1", "bernoulli:0.1", "")
    assert s.describe() == before
    with pytest.raises(PolicyError, match="direction"):
        s.apply("sideways", "", "const:1", "", "")
    changes = s.apply("backward", "camera", "const:300", "", "independent")
    assert len(changes) == 1 and changes[0].startswith("backward/camera delay=const:5")
    assert s.policies["backward/camera"].delay.ms == 300 and s.policies["backward/camera"].order == "independent"
    assert s.policies["forward/camera"].delay.ms == 5
    assert s.apply("backward", "camera", "const:300", "", "") == []  # no change, nothing logged


def test_wave_delays_are_the_simulators_draws_for_the_same_seed():
    """The k-th forward (backward) wave gets the k-th draw of the simulator's forward
    (backward) delay line for the same seed (`wavedrive.netem.sim.simulate`)."""
    seed = 11
    s = sched(delay="gev", seed=seed)
    fwd = [s.admit("in/c/op/fwd", b"", 0).drawn_ns for _ in range(50)]
    back = [s.admit("in/c/veh/back", b"", 0).drawn_ns for _ in range(50)]
    ss = np.random.SeedSequence(seed)
    r_fwd, r_back, _ = (np.random.default_rng(x) for x in ss.spawn(3))
    gev = parse_delay("gev")
    assert fwd == [int(round(d * 1e9)) for d in gev.sample_many(r_fwd, 50)]
    assert back == [int(round(d * 1e9)) for d in gev.sample_many(r_back, 50)]


def test_delay_steps_apply_at_scenario_times_in_the_simulator():
    """`simulate(delay_steps=...)` changes netem's policies at a scenario time, as the live
    runner's `netem set` does: the waves sent after it get the new delay."""
    from wavedrive.common.scenario import build
    from wavedrive.netem.sim import simulate

    r = simulate(build("lateral", 60.0, duration=4.0), delay="const:60", delay_steps=[(2.0, "const:300")])
    T1 = r.traces["T1"]
    assert set(np.round(T1[:99], 3)) == {0.06} and set(np.round(T1[101:], 3)) == {0.3}
    assert parse_step("8:const:300") == (8.0, "const:300")
    with pytest.raises(ValueError, match="T:SPEC"):
        parse_step("soon:const:300")


def test_block_drawn_delays_equal_one_draw_per_sample():
    """`Policy.draw_ns` takes a GEV's uniforms in blocks: the same delays, in the same order,
    as one `sample` per packet from a generator seeded alike (across block boundaries too)."""
    import numpy as np

    from wavedrive.netem.core import UNIFORM_BLOCK, make_policy, seed_generators

    pol = make_policy("forward/waves", "gev", "none", "fifo", seed=7, index=0)
    model = parse_delay("gev")
    rng, _ = seed_generators(7, 0, "forward/waves")
    n = 3 * UNIFORM_BLOCK + 5
    assert [pol.draw_ns() for _ in range(n)] == [round(model.sample(rng) * 1e9) for _ in range(n)]
    assert isinstance(rng, np.random.Generator)
    # The model changed within a block (as `wavedrive netem set` does), to one that draws nothing
    # and back to uniforms: the block's remaining uniforms go on, under the model of the time.
    steps = [("gev:xi=0.2,mu=80,sigma=20", 40), ("const:300", 3), ("uniform:10,90", 300), ("gev", 30)]
    for spec, k in steps:
        pol.delay = m = parse_delay(spec)
        got = [pol.draw_ns() for _ in range(k)]
        want = [round(m.sample(rng) * 1e9) for _ in range(k)]
        assert got == want, spec


@pytest.mark.parametrize("spec", ["gev", "gev:xi=0,mu=57,sigma=8", "gev:xi=0.5,mu=10,sigma=50", "gev:xi=-0.2,mu=60,sigma=10",
                                  "uniform:10,90"])
def test_block_ns_equals_from_uniform(spec):
    """A model's `block_ns` is ``round(from_uniform(u) * 1e9)`` of each uniform, bit for bit: the
    scheduler's delays (`Policy.draw_ns`) come from it. Edges: 0, below 1e-300, the largest double
    below 1, and a GEV whose lower tail goes below zero (clipped)."""
    import numpy as np

    m = parse_delay(spec)
    us = np.random.default_rng(3).random(20_000).tolist() + [0.0, 1e-320, 1e-300, 0.5, np.nextafter(1.0, 0.0), 1e-12]
    assert m.block_ns(us) == [round(m.from_uniform(u) * 1e9) for u in us]
    if spec == "gev:xi=0.5,mu=10,sigma=50":
        assert min(m.block_ns(us)) == 0  # the clip at zero is exercised
