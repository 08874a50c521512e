"""Random frames: any identifier (our inputs' included), length, flags."""

from __future__ import annotations

import pytest

from .conftest import assert_sound
from .scenarios import fuzz

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("seed", [1])
def test_random_frames(seed):
    out = fuzz(seed=seed)
    assert_sound(out)
    h = out.health
    assert h["rejected"] > 0 and h["queue_drops"] == 0
    # frames received = counted once: used (decoded), ignored, or rejected for one reason
    # (the codec's, or the engine's checks: bursts, another sender, time stamps); none
    # vanishes
    assert h["decoded"] + h["ignored"] + h["rejected"] == h["frames"] == h["frames_read"]
    # random payloads under our input ids are data to the engine: the estimators may
    # diverge, are reset and recover once the fuzz stops
    assert out.windows[0].recovery_s < 3.0
