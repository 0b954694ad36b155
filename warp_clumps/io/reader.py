"""Bounds-checked reading of little-endian binary files."""

from __future__ import annotations

import numpy as np

from ..errors import GroomFileError

__all__ = ["ByteReader"]


class ByteReader:
    """Reads typed values from a byte buffer, refusing any read past the end.

    Every error names the file, the byte offset and what was expected, so a
    corrupt count is caught before anything is allocated from it.
    """

    def __init__(self, data: bytes, name: str) -> None:
        self.data = data
        self.name = name
        self.offset = 0

    @property
    def remaining(self) -> int:
        return len(self.data) - self.offset

    def fail(self, message: str, offset: int | None = None) -> GroomFileError:
        return GroomFileError(f"{self.name}: byte {self.offset if offset is None else offset}: {message}")

    def require(self, size: int, what: str) -> None:
        if size < 0 or size > self.remaining:
            raise self.fail(f"{what} needs {size} bytes but only {self.remaining} remain "
                            f"(file is {len(self.data)} bytes)")

    def array(self, dtype: str, count: int, what: str) -> np.ndarray:
        dt = np.dtype(dtype)
        if count < 0:
            raise self.fail(f"{what}: negative count {count}")
        self.require(count * dt.itemsize, what)
        out = np.frombuffer(self.data, dtype=dt, count=count, offset=self.offset).copy()
        self.offset += count * dt.itemsize
        return out

    def scalar(self, dtype: str, what: str):
        return self.array(dtype, 1, what)[0].item()

    def seek(self, offset: int, what: str) -> None:
        if offset < 0 or offset > len(self.data):
            raise self.fail(f"{what} points at byte {offset}, outside the file of {len(self.data)} bytes")
        self.offset = offset

    def expect_end(self) -> None:
        if self.remaining:
            raise self.fail(f"{self.remaining} trailing bytes after the last strand")
