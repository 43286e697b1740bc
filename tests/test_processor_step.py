"""ConsensusAnnotationStep: lookup by frame index, save/load with the pipeline, no-op without index."""

import pandas as pd
import pytest
import torch
from lerobot.processor import DataProcessorPipeline
from lerobot.processor.converters import batch_to_transition, transition_to_batch
from lerobot.processor.pipeline import ProcessorStepRegistry

from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep

TABLE = {
    "index": torch.tensor([12, 10, 11, 13]),
    "quality.label": torch.tensor([1.0, 0.0, 1.0, 0.0]),
    "quality.score": torch.tensor([0.9, 0.1, 0.8, 0.2]),
    "quality.strength": torch.tensor([0.7, 0.3, 0.6, 0.4]),
}


def _pipeline(step):
    return DataProcessorPipeline([step], to_transition=batch_to_transition, to_output=transition_to_batch)


def test_registered_and_looks_up_by_index():
    assert ProcessorStepRegistry.get("consensus_annotation") is ConsensusAnnotationStep
    out = _pipeline(ConsensusAnnotationStep(table=TABLE))(
        {"action": torch.zeros(3, 2), "index": torch.tensor([13, 10, 12])}
    )
    assert out["quality.label"].tolist() == [0.0, 0.0, 1.0]
    assert out["quality.score"].tolist() == pytest.approx([0.2, 0.1, 0.9])
    assert out["quality.strength"].dtype == torch.float32 and out["quality.strength"].shape == (3,)


def test_unknown_index_raises_and_no_index_or_empty_table_is_noop():
    pipe = _pipeline(ConsensusAnnotationStep(table=TABLE))
    with pytest.raises(KeyError, match=r"\[99\]"):
        pipe({"action": torch.zeros(2, 2), "index": torch.tensor([10, 99])})
    out = pipe({"action": torch.zeros(2, 2)})
    assert not any(k.startswith("quality.") for k in out)
    empty = ConsensusAnnotationStep()
    assert not empty.has_labels() and empty.state_dict()["index"].numel() == 0
    out = _pipeline(empty)({"action": torch.zeros(1, 2), "index": torch.tensor([5])})
    assert "quality.label" not in out


def test_survives_save_and_load(tmp_path):
    _pipeline(ConsensusAnnotationStep(table=TABLE)).save_pretrained(tmp_path)
    assert list(tmp_path.glob("*consensus_annotation.safetensors"))
    loaded = DataProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="dataprocessorpipeline.json",
        to_transition=batch_to_transition,
        to_output=transition_to_batch,
    )
    out = loaded({"action": torch.zeros(2, 2), "index": torch.tensor([11, 12])})
    assert out["quality.score"].tolist() == pytest.approx([0.8, 0.9])


def test_from_dataset_root_reads_quality_columns(tmp_path):
    data = tmp_path / "data" / "chunk-000"
    data.mkdir(parents=True)
    pd.DataFrame(
        {
            "index": [0, 1, 2],
            "quality.label": [1.0, 0.0, 1.0],
            "quality.score": [0.5, 0.0, 1.0],
            "quality.strength": [0.9, 0.2, 0.8],
        }
    ).to_parquet(data / "file-000.parquet")
    step = ConsensusAnnotationStep.from_dataset_root(tmp_path)
    assert step.has_labels()
    out = _pipeline(step)({"action": torch.zeros(1, 2), "index": torch.tensor([1])})
    assert out["quality.label"].item() == 0.0 and out["quality.strength"].item() == pytest.approx(0.2)
    pd.DataFrame({"index": [0]}).to_parquet(data / "file-000.parquet")
    assert not ConsensusAnnotationStep.from_dataset_root(tmp_path).has_labels()
