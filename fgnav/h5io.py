"""Small HDF5 helpers shared by the run-log and estimate files: atomic writes and checked reads."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from fgnav.atomic import replacing
from fgnav.errors import FgnavInputError


@contextmanager
def atomic_h5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file beside ``path``; on success rename it onto ``path`` (``os.replace``).

    A crash or exception leaves ``path`` as it was (absent or the previous complete file).
    """
    with replacing(path) as tmp, h5py.File(tmp, "w") as h5:
        yield h5


def write_dataset(group: h5py.Group, name: str, value, units: str) -> None:
    """Write one dataset with its ``units`` attribute.

    Uncompressed: IMU noise does not compress (gzip saves 40% of a 6000 s run log and costs 4x the write time).
    """
    ds = group.create_dataset(name, data=np.asarray(value))
    ds.attrs["units"] = units


def write_attrs(obj: h5py.Group, attrs: dict) -> None:
    """Write a flat dict of attributes (numbers, strings, small arrays); None values are skipped."""
    for key, value in attrs.items():
        if value is None:
            continue
        if isinstance(value, bool):
            value = np.bool_(value)
        obj.attrs[key] = value


def read_attrs(obj: h5py.Group) -> dict:
    """Attributes as plain Python values (bytes decoded, 0-d arrays to scalars)."""
    out = {}
    for key, value in obj.attrs.items():
        if isinstance(value, bytes):
            value = value.decode()
        elif isinstance(value, np.ndarray) and value.ndim == 0:
            value = value.item()
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


def open_checked(path: str | os.PathLike, expected_format: str, supported_versions: tuple[int, ...]) -> h5py.File:
    """Open an HDF5 file for reading and check its ``format`` and ``version`` root attributes."""
    path = Path(path)
    if not path.is_file():
        raise FgnavInputError(f"{path}: file not found")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise FgnavInputError(f"{path}: not an HDF5 file ({exc})") from None
    fmt = h5.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    if fmt != expected_format:
        h5.close()
        raise FgnavInputError(f"{path}: root attribute 'format' is {fmt!r}, expected {expected_format!r}")
    version = h5.attrs.get("version")
    version = None if version is None else int(version)
    if version is None or version not in supported_versions:
        h5.close()
        raise FgnavInputError(
            f"{path}: root attribute 'version' is {version!r}; this fgnav reads versions {list(supported_versions)}"
        )
    if "epoch_gps_s" not in h5.attrs:
        h5.close()
        raise FgnavInputError(f"{path}: root attribute 'epoch_gps_s' is missing")
    return h5


def read_array(
    path: Path,
    group: h5py.Group,
    name: str,
    shape_check: Callable[[tuple], bool] | None = None,
    shape_text: str = "",
    required: bool = True,
    finite: bool = True,
) -> np.ndarray | None:
    """Read ``group/name`` as a numpy array, with a clear error naming the file and dataset when it is bad.

    ``finite``: refuse NaN and infinite values (off where NaN means "not computed", e.g. a covariance)."""
    if name not in group:
        if required:
            raise FgnavInputError(f"{path}: dataset '{group.name.rstrip('/')}/{name}' is missing")
        return None
    arr = group[name][()]
    if shape_check is not None and not shape_check(arr.shape):
        raise FgnavInputError(
            f"{path}: dataset '{group.name.rstrip('/')}/{name}' has shape {arr.shape}, expected {shape_text}"
        )
    if finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise FgnavInputError(f"{path}: dataset '{group.name.rstrip('/')}/{name}' holds {bad} non-finite values")
    return arr
