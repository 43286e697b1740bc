"""Columns of a LeRobot dataset's data parquet files, read with pyarrow (no LeRobotDataset, no decoding)."""

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def data_files(root: Path | str) -> list[Path]:
    """The dataset's data parquet files in the order LeRobot's dataset tools process them."""
    return sorted((Path(root) / "data").glob("*/*.parquet"))


def read_columns(root: Path | str, names: list[str]) -> dict[str, np.ndarray]:
    """Columns of all data parquet files as numpy arrays (N,) or (N, D), in ``data_files`` order.

    Names absent from the files are skipped; fixed-size list columns are stacked to 2-D.
    """
    files = data_files(root)
    if not files:
        raise FileNotFoundError(f"no data parquet files under {Path(root) / 'data'}")
    present = [n for n in names if n in pq.read_schema(files[0]).names]
    table = pa.concat_tables([pq.read_table(f, columns=present) for f in files])
    out = {}
    for name in present:
        array = table.column(name).combine_chunks()
        if pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type):
            width = len(array[0]) if len(array) else 0
            out[name] = array.flatten().to_numpy(zero_copy_only=False).reshape(len(array), width)
        else:
            out[name] = array.to_numpy(zero_copy_only=False)
    return out
