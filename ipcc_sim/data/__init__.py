"""Dataset storage: versioned Parquet shards (writer, validating reader, splits) and AV2 interop."""

from __future__ import annotations

from ipcc_sim.data.schema import SCHEMA_VERSION, SCHEMAS, TABLES, canonical_scene
from ipcc_sim.data.shards import (
    SPLITS,
    DatasetReader,
    DatasetWriter,
    count_scenes,
    dataset_summary,
    read_scenes,
    split_of,
)

__all__ = [
    "SCHEMA_VERSION",
    "SCHEMAS",
    "SPLITS",
    "TABLES",
    "DatasetReader",
    "DatasetWriter",
    "canonical_scene",
    "count_scenes",
    "dataset_summary",
    "read_scenes",
    "split_of",
]
