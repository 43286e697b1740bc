"""benchmarks/label_sensitivity.py: good- against bad-conditioned chunks from the same noise."""

import pytest
import torch

from benchmarks.label_sensitivity import sensitivity
from tests.policy_helpers import make_batch, make_policy


@pytest.mark.parametrize("stage", ["teacher", "distill"])
def test_a_policy_that_ignores_its_label_has_ratio_zero_and_one_that_reads_it_does_not(stage):
    policy = make_policy(stage=stage, mode="binary").eval()
    batches = [make_batch(4)]
    listening = sensitivity(policy, batches, draws=2)
    assert listening["ratio"] > 0.01 and listening["median_sampling_spread"] > 0
    with torch.no_grad():  # the quality value q no longer reaches the network (its "present" flag still does)
        policy.model.ema.quality_encoder[0].weight[:, 0] = 0
    deaf = sensitivity(policy, batches, draws=2)
    assert deaf["median_label_gap"] == 0 and deaf["ratio"] == 0
    assert deaf["observations"] == 4 and deaf["draws"] == 2


def test_a_policy_without_quality_conditioning_is_refused():
    with pytest.raises(ValueError, match="without quality conditioning .* no label to listen to"):
        sensitivity(make_policy(mode="off").eval(), [make_batch(2)], draws=1)
