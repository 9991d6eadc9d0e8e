"""haptic.batch: N environments stepped together give the single loop's numbers, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from haptic import sweep
from haptic.batch import BatchLoop, batch_key
from haptic.bilateral import FREE_SPACE, BilateralLoop, default_params
from haptic.loop import SIGNALS
from haptic.master import MasterSim
from haptic.operator import SpiralPath
from haptic.params import CONTROL_PERIOD_S

#: Three different configurations: friction, hand, path frequency and radius, mass all change.
SPEC = {
    "name": "batch-test",
    "seed": 3,
    "runs": 3,
    "base": {"turns": 1.0, "radius_end_m": 0.06, "compare_pd": True},
    "monte_carlo": {
        "friction_scale": {"uniform": [0.7, 1.3]},
        "hand_stiffness_scale": {"uniform": [0.8, 1.2]},
        "mass_scale": {"uniform": [0.8, 1.2]},
        "path_frequency_hz": {"uniform": [0.8, 1.4]},
    },
}


def _points():
    return sweep.expand_points(sweep.parse_spec(SPEC, "test"))


def _loop(point, mode):
    params = sweep.build_params(point, mode)
    sim = MasterSim(friction=params.friction, scene="scene.xml", axes=sweep.build_axes(point))
    return BilateralLoop(params, sweep.build_trajectory(point), sim=sim, environment=FREE_SPACE)


def _same(a, b) -> None:
    """Every signal equal sample by sample (NaN where the other is NaN)."""
    assert a.n_ticks == b.n_ticks
    for s in SIGNALS:
        x, y = a.signal(s), b.signal(s)
        assert np.array_equal(np.isnan(x), np.isnan(y)), s
        np.testing.assert_array_equal(np.nan_to_num(x), np.nan_to_num(y), err_msg=s)
    assert a.slave_clamps == b.slave_clamps


@pytest.mark.parametrize("mode", ["pd_sm", "pd", "none"])
def test_batch_equals_single_loops(mode):
    pts = _points()
    n = 1200
    single = [_loop(p, mode).run(n) for p in pts]
    batch = BatchLoop([_loop(p, mode) for p in pts])
    for a, b in zip(single, batch.run(n_ticks=n)):
        _same(a, b)
    # a second run from rest repeats the first
    for a, b in zip(single, batch.run(n_ticks=n)):
        _same(a, b)


@pytest.mark.parametrize("mode", ["pd_sm", "none"])
def test_compiled_physics_loop_equals_the_bindings(mode, tmp_path, monkeypatch):
    """haptic.mj_native's physics loop (the C mj_step called from compiled code) gives the bindings'
    numbers bit for bit: stiction and friction-free masters, two threads, a diverging environment."""
    from haptic import mj_native

    if not mj_native.available:
        pytest.skip(f"no native mj_step here: {mj_native.why_not}")
    monkeypatch.chdir(tmp_path)  # MuJoCo's divergence warning goes to MUJOCO_LOG.TXT in the cwd
    pts = _points()[:2]

    def loops():
        out = [_loop(p, mode) for p in pts]
        if mode == "pd_sm":
            out.append(_unstable_loop())
        return out

    ref = BatchLoop(loops(), native=False)
    assert not ref.native and ref.native_why_not == "native=False"
    want = ref.run(n_ticks=900)
    for threads in (1, 2):
        b = BatchLoop(loops(), native=True, threads=threads)
        try:
            assert b.native and b.native_why_not is None
            for a, r in zip(want, b.run(n_ticks=900)):
                if isinstance(a, Exception):
                    assert type(r) is type(a) and str(r) == str(a)
                else:
                    _same(a, r)
        finally:
            b.close()
    if mode == "pd_sm":
        assert isinstance(want[2], Exception)  # the diverging one did diverge


def test_a_mujoco_without_buffer_addresses_keeps_the_bindings_loop(monkeypatch):
    """Where the compiled loop cannot be built (here: a mujoco whose objects have no ``_address``),
    the batch says why and steps through the bindings, with the same numbers."""
    from haptic import mj_native

    if not mj_native.available:
        pytest.skip(f"no native mj_step here: {mj_native.why_not}")
    pts = _points()[:1]
    want = BatchLoop([_loop(pts[0], "pd_sm")], native=False).run(n_ticks=300)

    def no_address(*a, **k):
        raise AttributeError("'MjModel' object has no attribute '_address'")

    monkeypatch.setattr(mj_native, "address_table", no_address)
    b = BatchLoop([_loop(pts[0], "pd_sm")])
    assert not b.native and "_address" in b.native_why_not
    _same(want[0], b.run(n_ticks=300)[0])


def test_batch_paths_of_different_lengths_and_threads():
    """Each environment runs its own path's length; a thread pool changes nothing."""
    pts = _points()[:2]
    lengths = {_loop(p, "pd_sm").trajectory.n_steps for p in pts}
    assert len(lengths) == 2  # the two paths differ in duration
    single = [_loop(p, "pd_sm").run() for p in pts]
    for threads in (1, 2):
        b = BatchLoop([_loop(p, "pd_sm") for p in pts], threads=threads)
        try:
            for a, r in zip(single, b.run()):
                _same(a, r)
        finally:
            b.close()


def test_batch_records_the_sliding_flags_like_the_single_loop():
    """The batch publishes the kernel's sliding flags, as the single loop does."""
    pts = _points()[:2]
    single = [_loop(p, "pd_sm").run(800) for p in pts]
    out = BatchLoop([_loop(p, "pd_sm") for p in pts]).run(n_ticks=800, signals=("flags", "f_o"))
    for a, b in zip(single, out):
        np.testing.assert_array_equal(a.flags, b.flags)
        np.testing.assert_array_equal(a.f_o, b.f_o)
        assert (b.flags == 1.0).any()


def test_one_batch_runs_different_variants_like_single_loops():
    """The kernel's variant is a coefficient: eqest, super-twisting and the default boundary layer
    (one with two velocity filter stages) share one batch and still equal their single runs (the
    batch runs no safety net: the single runs go without it too, the relay variants trip it)."""
    traj = SpiralPath(turns=1.0).sample(CONTROL_PERIOD_S)
    p = default_params("pd_sm").replace(net=None)
    qs = [p.replace(compensator=tuple(c.replace(variant=v) for c in p.compensator)) for v in ("eqest", "super_twisting")]
    qs.append(p.replace(compensator=tuple(c.replace(velocity_filter_stages=2) for c in p.compensator)))
    loops = lambda: [BilateralLoop(q, traj, environment=FREE_SPACE) for q in qs]  # noqa: E731
    assert len({batch_key(lp) for lp in loops()}) == 1
    single = [lp.run(1000) for lp in loops()]
    for a, b in zip(single, BatchLoop(loops()).run(n_ticks=1000)):
        _same(a, b)


def test_the_batch_runs_the_loops_safety_net_like_the_single_loop():
    """Loops that carry the net (default_params' own) run it in the batch too (law_net_step over their
    rows): a 2.4 Hz spiral that saturates Y trips it, and every signal (flags with the net's levels
    included) equals the single runs; mixing loops with and without a net is refused."""
    fast = SpiralPath(turns=2.0, frequency_hz=2.4).sample(CONTROL_PERIOD_S)
    slow = SpiralPath(turns=1.0).sample(CONTROL_PERIOD_S)
    p = default_params("pd_sm")
    loops = lambda: [BilateralLoop(p, tr, environment=FREE_SPACE) for tr in (fast, slow)]  # noqa: E731
    single = []
    for lp in loops():
        single.append(lp.run(3000))
        single[-1].net = lp.law.net_summary()
    assert single[0].net["fell_back"] and not single[1].net["fell_back"]
    b = BatchLoop(loops())
    assert b.net
    for a, r in zip(single, b.run(n_ticks=3000)):
        _same(a, r)
    assert (single[0].flags >= 16.0).any()  # the net's level flag (FLAG_NET_PD) was recorded
    with pytest.raises(ValueError, match="safety net"):
        BatchLoop([BilateralLoop(p, slow, environment=FREE_SPACE),
                   BilateralLoop(p.replace(net=None), slow, environment=FREE_SPACE)])


def test_batch_slave_limiter_clamps_like_the_single_loop():
    traj = SpiralPath(turns=1.0).sample(CONTROL_PERIOD_S)
    p = default_params("pd_sm")
    tight = p.replace(slave_limits=dataclasses.replace(p.slave_limits, max_translation=2e-6,
                                                       max_translation_rate_per_s=2e-4))
    loops = lambda: [BilateralLoop(q, traj, environment=FREE_SPACE) for q in (p, tight)]  # noqa: E731
    single = [lp.run(2000) for lp in loops()]
    assert single[0].slave_clamps == 0 and single[1].slave_clamps > 100
    for a, b in zip(single, BatchLoop(loops()).run(n_ticks=2000)):
        _same(a, b)


def _unstable_loop():
    """A grip spring far too stiff for the period: the tick's forces blow up within ~100 ticks (no
    safety net, as the sweep's loops it runs beside)."""
    p = default_params("pd_sm").replace(net=None)
    hand = dataclasses.replace(p.hand, grip_stiffness_n_per_m=1e9)
    return BilateralLoop(p.replace(hand=hand), SpiralPath(turns=1.0).sample(CONTROL_PERIOD_S),
                         environment=FREE_SPACE)


def test_a_diverging_environment_fails_alone(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the divergence warning to MUJOCO_LOG.TXT in the cwd
    pts = _points()[:1]
    with pytest.raises((ValueError, FloatingPointError)) as single_exc:
        _unstable_loop().run(600)
    out = BatchLoop([_loop(pts[0], "pd_sm"), _unstable_loop()]).run(n_ticks=600)
    assert type(out[1]) is type(single_exc.value) and str(out[1]).split(",")[0] == str(single_exc.value).split(",")[0]
    _same(_loop(pts[0], "pd_sm").run(600), out[0])


def test_batch_refuses_what_it_does_not_batch():
    pts = _points()[:2]
    with pytest.raises(ValueError, match="differ from loop 0"):
        BatchLoop([_loop(pts[0], "pd_sm"), _loop(pts[1], "pd")])
    assert batch_key(_loop(pts[0], "pd")) != batch_key(_loop(pts[0], "pd_sm"))
    traj = SpiralPath(turns=1.0).sample(CONTROL_PERIOD_S)
    with pytest.raises(ValueError, match="free space"):
        BatchLoop([BilateralLoop(default_params("pd_sm"), traj)])  # the scene's wall is on
    with pytest.raises(ValueError, match="at least one"):
        BatchLoop([])
    with pytest.raises(ValueError, match="unknown tick signal"):
        BatchLoop([_loop(pts[0], "pd")]).run(signals=("f_o", "nope"))


def test_sweep_batched_records_equal_one_loop_per_point():
    pts = _points()
    single = [sweep.run_point(p) for p in pts]
    batched = sweep.run_batch(pts)
    for a, b in zip(single, batched):
        assert a["id"] == b["id"] and a["error"] is None and b["error"] is None
        ma = {k: v for k, v in a["metrics"].items() if k != "sim_wall_s"}
        mb = {k: v for k, v in b["metrics"].items() if k != "sim_wall_s"}
        assert ma == mb


def test_auto_batch_size():
    assert sweep.auto_batch_size(16, 2) == 8
    assert sweep.auto_batch_size(200, 2) == 25
    assert sweep.auto_batch_size(3, 2) == 2
    assert sweep.auto_batch_size(1000, 1) <= sweep.MAX_AUTO_BATCH
