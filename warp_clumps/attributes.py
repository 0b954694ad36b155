"""Attribute bookkeeping between the groom and the kernels: float columns and per-group modes."""

from __future__ import annotations

import numpy as np

__all__ = ["float_columns", "split_columns", "mode_per_group", "column_inv_quantum"]


def float_columns(attributes: dict[str, np.ndarray], length: int
                  ) -> tuple[np.ndarray, list[tuple[str, tuple, int]], list[str]]:
    """Stack every float attribute whose values are all finite into one float32 ``[length, D]`` array.

    Returns:
        The columns; per attribute stacked, ``(name, trailing shape, column count)``; and the names
        of the float attributes left out for a NaN or infinite value (a mean of them would be too).
    """
    layout: list[tuple[str, tuple, int]] = []
    blocks = []
    left_out = []
    for name, values in attributes.items():
        if values.dtype.kind != "f":
            continue
        flat = values.reshape(length, -1).astype(np.float32)
        if not np.isfinite(flat).all():
            left_out.append(name)
            continue
        layout.append((name, values.shape[1:], flat.shape[1]))
        blocks.append(flat)
    columns = np.concatenate(blocks, axis=1) if blocks else np.zeros((length, 0), np.float32)
    return np.ascontiguousarray(columns), layout, left_out


def split_columns(columns: np.ndarray, layout: list[tuple[str, tuple, int]]) -> dict[str, np.ndarray]:
    """Inverse of :func:`float_columns` for rows of another length."""
    out = {}
    start = 0
    rows = columns.shape[0]
    for name, shape, width in layout:
        out[name] = columns[:, start:start + width].reshape((rows, *shape))
        start += width
    return out


def column_inv_quantum(columns: np.ndarray) -> np.ndarray:
    """Per-column fixed-point scale: the largest magnitude maps to 2**31."""
    if columns.shape[1] == 0:
        return np.ones(1, np.float32)
    largest = (np.abs(columns).max(axis=0) if columns.shape[0] else np.zeros(columns.shape[1])).astype(np.float64)
    # the scale must stay finite in float32: for magnitudes under about 2e-29 it stops at 1e38, which
    # still keeps 1e-31 to seven digits (a floor of 1e-30 on the magnitude made the scale infinite)
    scale = 2.0**31 / np.where(largest > 0, largest, 1.0)
    return np.where(largest > 0, np.minimum(scale, 1e38), 1.0).astype(np.float32)


def mode_per_group(groups: np.ndarray, values: np.ndarray, group_count: int) -> np.ndarray:
    """The most common value of each group (ties to the smallest value), vectorised.

    Used for integer and string attributes, which have no mean. Rows of a
    multi-column attribute are compared whole. A group with no member gets
    the overall first value.
    """
    flat = values.reshape(values.shape[0], -1) if values.ndim > 1 else values[:, None]
    _, row_id = np.unique(flat, axis=0, return_inverse=True)
    row_id = row_id.reshape(-1)
    pair = groups.astype(np.int64) * (row_id.max() + 1) + row_id
    unique_pairs, counts = np.unique(pair, return_counts=True)
    pair_group = unique_pairs // (row_id.max() + 1)
    pair_row = unique_pairs % (row_id.max() + 1)
    # best per group: highest count, then smallest value id (np.lexsort sorts by the last key first)
    order = np.lexsort((pair_row, -counts, pair_group))
    first = np.ones(order.size, dtype=bool)
    first[1:] = pair_group[order][1:] != pair_group[order][:-1]
    chosen_rows = np.zeros(group_count, dtype=np.int64)
    chosen_rows[pair_group[order][first]] = pair_row[order][first]
    representative = np.zeros(row_id.max() + 1, dtype=np.int64)
    representative[row_id] = np.arange(row_id.size)
    return values[representative[chosen_rows]]
