"""Reading rerun recordings back (rerun's own ``rerun.chunk.RrdReader``), for the tests that write them."""

from __future__ import annotations

import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

_SKIP_COLUMNS = {"rerun.controls.RowId", "log_time"}


def read_rrd(path: Path) -> dict[str, list[dict[str, Any]]]:
    """entity path → rows; a row maps ``step`` / ``sim_time`` (s) / component names to values.

    Static rows have no ``step``. Read with ``RrdReader(path).stream()`` so it also works for a
    file whose footer has not been written yet.
    """
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" warning for still-open files
        reader = RrdReader(path)
        for chunk in reader.stream():
            batch = chunk.to_record_batch()
            columns: dict[str, list[Any]] = {}
            for name in batch.schema.names:
                if name in _SKIP_COLUMNS:
                    continue
                col = batch.column(name)
                if name == "sim_time":
                    columns[name] = [None if v is None else v * 1e-9
                                     for v in col.cast(pa.int64()).to_pylist()]
                else:
                    columns[name] = col.to_pylist()
            for i in range(batch.num_rows):
                rows[chunk.entity_path].append(
                    {k: v[i] for k, v in columns.items() if v[i] is not None}
                )
    return rows


def by_step(rows: dict[str, list[dict[str, Any]]], entity: str, component: str) -> dict[int, np.ndarray]:
    """{step: component value as an array} for one entity's temporal rows."""
    out = {}
    for row in rows["/" + entity]:
        if "step" in row and component in row:
            value = np.asarray(row[component], dtype=float)
            # An empty batch reads back as []; every batch that can be empty here is of 3-vectors.
            out[row["step"]] = value if value.size else np.zeros((0, 3))
    return out


def static_value_list(rows: dict[str, list[dict[str, Any]]], entity: str, component: str) -> list[Any]:
    values = [r[component] for r in rows["/" + entity] if "step" not in r and component in r]
    assert len(values) == 1, f"{entity}:{component}: {len(values)} static values"
    return values[0]


def static_value(rows: dict[str, list[dict[str, Any]]], entity: str, component: str) -> np.ndarray:
    return np.asarray(static_value_list(rows, entity, component), dtype=float)


def has_footer(path: Path) -> bool:
    """True when the file was closed properly (``RrdReader.store()`` needs the footer)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            RrdReader(path).store()
        except RuntimeError as err:  # rerun 0.41: "Legacy RRD without footer: <path> ..."
            if "without footer" in str(err):
                return False
            raise
    return True
