"""Small HDF5 helpers shared by the run-log and estimate files: atomic writes and checked reads."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import hdf5plugin  # registers the Blosc filter with HDF5 (compressed run-log datasets: storage_options)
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


#: Datasets of at least this many bytes are chunked along their first (time) axis and compressed.
COMPRESS_MIN_BYTES = 1 << 16
#: Target bytes of one chunk: a time window read decompresses at most one chunk beyond it at each end.
CHUNK_BYTES = 1 << 18


def storage_options(value: np.ndarray) -> dict:
    """Chunking and compression of one dataset: small ones contiguous; larger ones in chunks of at most
    :data:`CHUNK_BYTES` of whole rows (a power of two of them), compressed by Blosc (LZ4 with bit shuffle,
    ~0.5 GB/s each way on one core).

    What it pays, measured on the 1500 s paper run log: time columns and integer columns shrink to 3-6 %, noisy
    float64 samples to 68-88 % (their mantissas are noise), smooth truth columns to 53-72 %. Lossless: every
    value reads back bit for bit."""
    if value.nbytes < COMPRESS_MIN_BYTES or value.ndim == 0 or value.dtype.kind not in "fiub":
        return {}
    row_bytes = max(1, value.nbytes // max(1, len(value)))
    # a power of two of rows: the bit shuffle works on blocks of 8 elements and leaves a chunk of any other
    # length unshuffled (a 100 Hz time column then keeps 52 % of its size instead of 3 %)
    rows = 1 << int(np.log2(max(8, min(len(value), CHUNK_BYTES // row_bytes))))
    return {"chunks": (rows, *value.shape[1:]),
            **hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.BITSHUFFLE)}


def write_dataset(group: h5py.Group, name: str, value, units: str, compress: bool = False) -> None:
    """Write one dataset with its ``units`` attribute; ``compress``: chunked by time and compressed when large
    (:func:`storage_options`, the run log's sensor and truth columns)."""
    value = np.asarray(value)
    ds = group.create_dataset(name, data=value, **(storage_options(value) if compress else {}))
    ds.attrs["units"] = units


def time_rows(t: h5py.Dataset, window: tuple[float, float] | None) -> slice:
    """The rows of a sorted time dataset with ``t0 <= t < t1`` (all rows when ``window`` is None), found by
    bisection on the file: about 2 log2(N) single values are read, each from one (cached) chunk."""
    n = len(t)
    if window is None:
        return slice(0, n)
    t0, t1 = window

    def first_at_or_after(x: float) -> int:
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if t[mid] < x:
                lo = mid + 1
            else:
                hi = mid
        return lo

    return slice(first_at_or_after(t0), first_at_or_after(t1))


def write_counts(group: h5py.Group, name: str, value: np.ndarray, lsb: float, units: str) -> bool:
    """Write a quantised float column as int32 counts of ``lsb`` (read back by :func:`read_array` as
    ``lsb * counts``, the float the quantiser computed: bit for bit) when every value is such a multiple and
    the counts fit; returns False, writing nothing, otherwise. A 10 ug accelerometer's counts compress to a
    tenth of its float64 samples."""
    value = np.asarray(value, dtype=np.float64)
    if not lsb > 0 or value.size == 0:
        return False
    counts = np.round(value / lsb)
    if np.max(np.abs(counts)) >= 2**31 or not np.array_equal(lsb * counts, value):
        return False
    counts = counts.astype(np.int32)
    ds = group.create_dataset(name, data=counts, **storage_options(counts))
    ds.attrs["units"] = units
    ds.attrs["lsb"] = float(lsb)
    return True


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
    rows: slice | None = None,
) -> np.ndarray | None:
    """Read ``group/name`` as a numpy array, with a clear error naming the file and dataset when it is bad.

    ``finite``: refuse NaN and infinite values (off where NaN means "not computed", e.g. a covariance).
    ``rows``: read only these rows (a time window, :func:`time_rows`); the shape check sees the rows read.
    An integer dataset with an ``lsb`` attribute holds counts of that unit and is returned as ``lsb * counts``
    (a quantised sensor stored exactly: :func:`write_counts`)."""
    if name not in group:
        if required:
            raise FgnavInputError(f"{path}: dataset '{group.name.rstrip('/')}/{name}' is missing")
        return None
    ds = group[name]
    arr = ds[()] if rows is None or ds.ndim == 0 else ds[rows]
    if arr.dtype.kind in "iu" and "lsb" in ds.attrs:
        arr = float(ds.attrs["lsb"]) * arr.astype(np.float64)
    if shape_check is not None and not shape_check(arr.shape):
        raise FgnavInputError(
            f"{path}: dataset '{group.name.rstrip('/')}/{name}' has shape {arr.shape}, expected {shape_text}"
        )
    if finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise FgnavInputError(f"{path}: dataset '{group.name.rstrip('/')}/{name}' holds {bad} non-finite values")
    return arr
