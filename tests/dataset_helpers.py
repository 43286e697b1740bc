"""Edits of small test datasets shared by the tests."""

from pathlib import Path

import pyarrow as pa
import pyarrow.compute  # noqa: F401  (registers pa.compute)
import pyarrow.parquet as pq

from lerobot_contrastive.data.parquet_columns import data_files


def relabel_episode(root: Path, episode: int, label: float | None = None) -> pa.Table:
    """Rewrites the per-frame `quality.label` of `episode` in the first data file of the dataset at `root`: `label`,
    or the flipped label (1 - label) when None; the rest of the file as it was. Returns the table before the edit."""
    path = data_files(root)[0]
    table = pq.read_table(path)
    col = table.schema.get_field_index("quality.label")
    field = table.schema.field(col)
    chosen = pa.compute.equal(table.column("episode_index"), episode)
    new = pa.scalar(label, field.type) if label is not None else pa.compute.subtract(1.0, table.column(col))
    labels = pa.compute.if_else(chosen, new, table.column(col)).cast(field.type)
    pq.write_table(table.set_column(col, field, labels), path)
    return table
