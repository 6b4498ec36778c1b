"""A run's log written into its result file as the run goes (issue 15: memory that does
not grow with the duration).

:class:`ResultStream` is the sink of :meth:`pvfc.sim.loop.ClosedLoop.run`: each chunk
of samples is written into a NetCDF-4 file (h5netcdf, an unlimited ``time`` dimension)
under a temporary name beside the final one; :meth:`ResultStream.commit` adds the
coordinates, the embedded scenario, the status and the content digest (the same
attributes and digest as :func:`pvfc.sim.result_file.save_result`) and renames the file onto
its name. A crash leaves no file under the final name.

The run's :class:`~pvfc.sim.result.Result` then reads its arrays from the file, one
variable at a time (:class:`FileData`), so the metrics and figures of an hour at full
rate hold a few variables in memory, never the whole log. The file reads back with
:func:`pvfc.io.netcdf.load_result` like any other; its arrays are the bits the
in-memory run gives (a test checks this).
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from pvfc.safeio.atomic import temp_beside
from pvfc.sim.result_file import define_variables, write_coordinates

#: samples per HDF5 chunk along ``time`` (compression off: the arrays are float64 noise)
H5_CHUNK = 4096


class FileData(Mapping):
    """The result variables of a result file, each read from the file when asked for.

    A read-only mapping (name → ndarray): every ``data[name]`` opens the file and reads
    that variable whole; nothing is cached, so holding one costs one variable's memory.

    Parameters
    ----------
    path : path-like
        The result file.
    names : list of str
        The variables it holds.
    stream : ResultStream, optional
        The stream still writing the file: read through its open handle until it
        commits, then from ``path``.
    """

    def __init__(self, path, names, stream=None):
        self.path = Path(path)
        self._names = list(names)
        self._stream = stream

    def __getitem__(self, name: str) -> np.ndarray:
        """Read variable ``name`` from the file.

        Parameters
        ----------
        name : str
            A result variable.

        Returns
        -------
        ndarray
        """
        if name not in self._names:
            raise KeyError(name)
        st = self._stream
        if st is not None and not st._committed:
            return np.asarray(st._f.variables[name][...])
        if st is not None:
            self.path = st.path
        import h5py  # start-up time: only a streamed result reads its file

        with h5py.File(self.path, "r") as f:
            return np.asarray(f[name][...])

    def __iter__(self) -> Iterator[str]:
        """The variable names, in the order written."""
        return iter(self._names)

    def __len__(self) -> int:
        """Number of variables."""
        return len(self._names)

    def __repr__(self) -> str:
        return f"FileData({str(self.path)!r}, {len(self._names)} variables)"


#: free space kept beyond a chunk's bytes (HDF5's metadata, the coordinates at commit)
ROOM = 4 * 2**20


def _room_for(path: Path, nbytes: int) -> None:
    """Raise ``ENOSPC`` before a chunk is handed to HDF5 on a device without room for
    it: HDF5 (through h5py) can crash the process when the file system fills up in
    the middle of a write, where a refusal beforehand is an ordinary error."""
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return
    if free < 2 * nbytes + ROOM:
        raise OSError(errno.ENOSPC, "No space left on device", str(path))


class ResultStream:
    """A result file written chunk by chunk: the log sink of a long run.

    Implements the sink contract of :meth:`pvfc.sim.loop.ClosedLoop.run`
    (``write``, ``truncate``, ``data``), then :meth:`commit` once the run's
    :class:`~pvfc.sim.result.Result` exists. As a context manager it discards the
    temporary file when the block ends without a commit.

    Parameters
    ----------
    path : path-like
        The final file (``result.nc``); its folder must exist. Nothing appears under
        this name before :meth:`commit`.
    """

    def __init__(self, path):
        import h5netcdf  # start-up time: h5netcdf is imported by the writers only

        self.path = Path(path)
        self.tmp = Path(temp_beside(self.path, "stream"))
        self._f = h5netcdf.File(self.tmp, "w")
        self._f.dimensions["time"] = None
        self._names: list[str] = []
        self._n = 0
        self._committed = False

    def write(self, start: int, data: dict) -> None:
        """Write samples ``start, start + 1, …`` of every variable.

        Parameters
        ----------
        start : int
            Index of the first sample (the samples written so far).
        data : dict of str to ndarray
            Name → ``(n, …)`` array, time first; the same names in every call.
        """
        if start != self._n:
            raise ValueError(f"chunks out of order: sample {start} after {self._n}")
        n = next(iter(data.values())).shape[0] if data else 0
        _room_for(self.tmp, sum(np.asarray(v).nbytes for v in data.values()))
        if not self._names:
            self._names = define_variables(self._f, data, chunks=H5_CHUNK)
        self._f.resize_dimension("time", start + n)
        for name in self._names:
            self._f.variables[name][start : start + n] = np.asarray(data[name])
        self._n = start + n

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` samples (a run that diverged).

        Parameters
        ----------
        n : int
            Samples to keep (at most those written).
        """
        if n > self._n:
            raise ValueError(f"truncate to {n} samples: only {self._n} written")
        if n < self._n:
            self._f.resize_dimension("time", n)
            self._n = n

    def data(self) -> FileData:
        """The variables written so far, read from the file.

        Returns
        -------
        FileData
        """
        return FileData(self.path if self._committed else self.tmp, self._names, self)

    def commit(self, result) -> Path:
        """Add the coordinates and attributes, close, and rename onto :attr:`path`.

        ``result.data`` becomes a :class:`FileData` of the final file.

        Parameters
        ----------
        result : Result
            The run, whose ``data`` came from :meth:`data`.

        Returns
        -------
        Path
            The final file.
        """
        f = self._f
        result.data = FileData(self.tmp, self._names, self)  # the digest reads the log
        write_coordinates(f, result)
        f.close()
        os.replace(self.tmp, self.path)
        self._committed = True
        result.data = FileData(self.path, self._names)
        result.extra["file"] = str(self.path)
        return self.path

    def __enter__(self) -> ResultStream:
        """The stream itself; leaving the block by an exception before :meth:`commit`
        discards the temporary file."""
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Discard the file unless committed (an exception, or no :meth:`commit`)."""
        if not self._committed:
            self.discard()

    def discard(self) -> None:
        """Close and delete the temporary file (the run failed)."""
        with contextlib.suppress(Exception):  # already closed or broken: it goes anyway
            self._f.close()
        if not self._committed:
            self.tmp.unlink(missing_ok=True)
