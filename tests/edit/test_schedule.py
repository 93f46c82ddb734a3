"""Per-iteration decisions: timestep schedule, p_local draw, regulariser schedule, seeded streams."""

import pytest
import torch

from gaussedit.edit.config import EditConfig, PiecewiseValue, RegularizerSchedule, TimestepSchedule
from gaussedit.edit.schedule import (
    p_local_at,
    piecewise_index,
    plan_step,
    regularizer_active,
    timestep_range,
)
from gaussedit.run.streams import derive_seed, iteration_generator


def test_default_timestep_schedule_is_the_papers():
    s = TimestepSchedule()
    assert timestep_range(s, 0) == (0.02, 0.98)
    assert timestep_range(s, 599) == (0.02, 0.98)
    assert timestep_range(s, 600) == (0.02, 0.55)
    assert timestep_range(s, 1199) == (0.02, 0.55)


def test_piecewise_schedule_with_several_milestones():
    s = TimestepSchedule(milestones=[10, 20], ranges=[(0.1, 0.9), (0.2, 0.8), (0.3, 0.4)])
    assert [timestep_range(s, i) for i in (0, 9, 10, 19, 20, 1000)] == [
        (0.1, 0.9), (0.1, 0.9), (0.2, 0.8), (0.2, 0.8), (0.3, 0.4), (0.3, 0.4)
    ]  # fmt: skip
    assert piecewise_index([], 5) == 0


def test_p_local_constant_and_scheduled():
    assert p_local_at(EditConfig(p_local=0.3), 100) == 0.3
    cfg = EditConfig(p_local=0.3, p_local_schedule=PiecewiseValue(milestones=[5], values=[1.0, 0.25]))
    assert p_local_at(cfg, 4) == 1.0
    assert p_local_at(cfg, 5) == 0.25


def test_p_local_draw_frequency_and_extremes():
    cfg = EditConfig(p_local=0.3)
    modes = [plan_step(cfg, i, iteration_generator(7, i), has_regularizer=False).mode for i in range(2000)]
    frac = modes.count("local") / len(modes)
    assert 0.26 < frac < 0.34  # binomial(2000, 0.3): sd ≈ 0.01
    for p, expected in ((1.0, "local"), (0.0, "global")):
        cfg = EditConfig(p_local=p)
        assert {plan_step(cfg, i, iteration_generator(1, i), has_regularizer=False).mode for i in range(200)} == {
            expected
        }


def test_plan_step_is_deterministic_and_leaves_the_stream_in_a_fixed_place():
    cfg = EditConfig(p_local=0.5)
    for has_reg in (False, True):
        g1, g2 = iteration_generator(3, 17), iteration_generator(3, 17)
        a = plan_step(cfg, 17, g1, has_regularizer=has_reg)
        b = plan_step(cfg, 17, g2, has_regularizer=has_reg)
        assert a == b
        # The next draw (the cameras) does not depend on the regulariser setting.
        assert torch.equal(torch.rand(3, generator=g1), torch.rand(3, generator=g2))
    g3, g4 = iteration_generator(3, 17), iteration_generator(3, 17)
    plan_step(EditConfig(p_local=0.1), 17, g3, has_regularizer=True)
    plan_step(EditConfig(p_local=0.9), 17, g4, has_regularizer=False)
    assert torch.equal(torch.rand(3, generator=g3), torch.rand(3, generator=g4))


def test_iteration_streams_differ_and_seed_derivation_is_stable():
    a = torch.rand(4, generator=iteration_generator(0, 0))
    b = torch.rand(4, generator=iteration_generator(0, 1))
    c = torch.rand(4, generator=iteration_generator(1, 0))
    assert not torch.equal(a, b) and not torch.equal(a, c)
    assert derive_seed(5, 1, 2) == derive_seed(5, 1, 2)
    assert 0 <= derive_seed(2**40, 3) < 2**63


def test_regularizer_alternate_every_k():
    s = RegularizerSchedule(mode="alternate", every=2)
    assert [regularizer_active(s, i, 0.9) for i in range(6)] == [False, True] * 3
    s = RegularizerSchedule(mode="alternate", every=3, start=2, stop=9)
    active = [i for i in range(12) if regularizer_active(s, i, 0.9)]
    assert active == [4, 7]


def test_regularizer_probability_and_windows():
    s = RegularizerSchedule(mode="probability", probability=0.25)
    assert regularizer_active(s, 0, 0.2) and not regularizer_active(s, 0, 0.3)
    s = RegularizerSchedule(mode="windows", windows=[(0, 2), (5, 6)])
    assert [i for i in range(8) if regularizer_active(s, i, 0.0)] == [0, 1, 5]


@pytest.mark.parametrize("view, expected", [("local", {"local"}), ("global", {"global"})])
def test_regularizer_steps_use_the_configured_view(view, expected):
    cfg = EditConfig(p_local=0.5, regularizer=RegularizerSchedule(every=1, view=view))
    plans = [plan_step(cfg, i, iteration_generator(0, i), has_regularizer=True) for i in range(50)]
    assert {p.guidance for p in plans} == {"regularizer"}
    assert {p.mode for p in plans} == expected
    cfg = EditConfig(p_local=0.5, regularizer=RegularizerSchedule(every=1, view="adaptive"))
    plans = [plan_step(cfg, i, iteration_generator(0, i), has_regularizer=True) for i in range(50)]
    assert {p.mode for p in plans} == {"local", "global"}
    no_reg = [plan_step(cfg, i, iteration_generator(0, i), has_regularizer=False) for i in range(50)]
    assert {p.guidance for p in no_reg} == {"primary"}
