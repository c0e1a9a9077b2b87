"""Ratio schedules: p at given episodes, validation naming the field."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.data.schedule import RatioSchedule, mean_schedule_p, schedule_p


def _values(s, episodes):
    return np.asarray(jax.vmap(lambda e: schedule_p(s, e, episodes))(jnp.arange(episodes)))


def test_linear_from_p0_at_the_first_episode_to_p1_at_the_last():
    s = RatioSchedule("linear", p0=0.75, p1=0.25)
    np.testing.assert_allclose(_values(s, 5), [0.75, 0.625, 0.5, 0.375, 0.25], rtol=1e-6)
    assert float(schedule_p(s, 0, 1)) == 0.75
    assert mean_schedule_p(s, 5) == pytest.approx(0.5)


def test_steps_hold_each_value_from_its_episode_on():
    s = RatioSchedule("steps", episodes=(0, 3, 5), p=(1.0, 0.5, 0.0))
    np.testing.assert_array_equal(_values(s, 7), [1, 1, 1, 0.5, 0.5, 0, 0])
    assert s.describe() == "steps: 1 from episode 0, 0.5 from episode 3, 0 from episode 5 (exact)"


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(kind="linear", p0=1.2, p1=0.0), r"schedule\.p0: 1.2 is outside \[0, 1\]"),
    (dict(kind="linear", p0=0.5), r"schedule\.p1: kind 'linear' needs p0 and p1"),
    (dict(kind="steps", episodes=(0, 5, 3), p=(1, 0.5, 0)),
     r"schedule\.episodes: \[0, 5, 3\] is not strictly increasing"),
    (dict(kind="steps", episodes=(2, 5), p=(1, 0)), r"schedule\.episodes: the first step"),
    (dict(kind="steps", episodes=(0, 5), p=(1,)), r"schedule\.p: 1 values for 2 episodes"),
    (dict(kind="steps", episodes=(0, 5), p=(1, -0.5)), r"schedule\.p: -0.5 is outside"),
    (dict(kind="steps", episodes=(0, 10), p=(1, 0)), r"schedule\.episodes: step point 10 is "
                                                      r"never reached"),
    (dict(kind="steps", episodes=(0, 2.5), p=(1, 0)), r"not a whole episode"),
    (dict(kind="linear", p0=0.5, p1=0.5, sampling="per-slot"),
     r"schedule\.sampling: 'per-slot' is not one of \['exact', 'bernoulli'\]"),
])
def test_bad_schedules_are_refused_naming_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RatioSchedule(**kwargs).check(10)
