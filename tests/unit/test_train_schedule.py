import math

import pytest

from avatar.train.schedule import lr_factor


def test_schedules_start_at_one_and_decay_to_zero():
    assert [lr_factor("constant", i, 10) for i in (0, 5, 9)] == [1.0, 1.0, 1.0]
    assert [lr_factor("linear", i, 10) for i in (0, 5, 9)] == pytest.approx([1.0, 0.5, 0.1])
    assert [lr_factor("cosine", i, 10) for i in (0, 5, 10)] == pytest.approx([1.0, 0.5, 0.0], abs=1e-12)
    assert lr_factor("cosine", 2, 10) == pytest.approx(0.5 * (1 + math.cos(0.2 * math.pi)))
    # cosine stays above linear in the first half and below it in the second
    assert lr_factor("cosine", 3, 10) > lr_factor("linear", 3, 10) and lr_factor("cosine", 7, 10) < lr_factor("linear", 7, 10)


def test_unknown_schedule_is_rejected():
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        lr_factor("exponential", 0, 10)
