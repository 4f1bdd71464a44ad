"""Small helpers shared by the tactile stage modules: Parquet tables and .npy arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_table(path: Path) -> dict[str, np.ndarray]:
    """A Parquet file as {column: numpy array}."""
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    return {name: t.column(name).to_numpy(zero_copy_only=False) for name in t.column_names}


def write_table(path: Path, columns: dict[str, np.ndarray | list]) -> None:
    """{column: values} as a zstd Parquet file (deterministic for the same pyarrow version)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({k: np.asarray(v) for k, v in columns.items()}), path,
                   compression="zstd")


def take(columns: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[rows] for k, v in columns.items()}


def load(folder: Path, *names: str) -> list[np.ndarray]:
    return [np.load(folder / f"{n}.npy") for n in names]
