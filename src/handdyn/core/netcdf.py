"""Labelled multi-dimensional results written as netCDF-4 (HDF5) files, without xarray.

A :class:`LabelledData` holds what an ``xarray.Dataset`` of a result holds (variables over named dimensions,
coordinates, attributes) and :func:`write_netcdf` writes it through ``h5netcdf`` (the engine xarray itself
writes with), so that ``xarray.open_dataset`` reads the file back as the Dataset it describes
(:meth:`LabelledData.to_xarray`).  Why not build an ``xarray.Dataset`` and call ``to_netcdf``: constructing
any Dataset imports dask (xarray checks every array for a dask array, and dask is installed for the parallel
runs), which with xarray itself cost about a second of every ``handdyn inverse`` -- more than its whole
computation (issue 22).  This module is the project's one netCDF writer: every command writes through
:meth:`handdyn.core.results.OutputDir.write_netcdf`, which calls it.

Absent values are NaN in memory and are written as the declared fill value (the variable's ``_FillValue``
attribute), so netCDF readers see them masked, never as numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np


class Variable(NamedTuple):
    """One variable: its dimension names, its values (shape matching them) and its attributes (units,
    long_name, ...; values str, numbers or 1-D numeric arrays); ``compress``: zlib level 4 on write."""

    dims: tuple
    values: np.ndarray
    attrs: Mapping[str, Any] = {}
    compress: bool = False


def as_variable(v) -> Variable:
    """A :class:`Variable` from itself or from a tuple ``(dims, values[, attrs])`` (xarray's form)."""
    if isinstance(v, Variable):
        return v
    dims, values, *rest = v
    dims = (dims,) if isinstance(dims, str) else tuple(dims)
    return Variable(dims, np.asarray(values), dict(rest[0]) if rest else {})


class LabelledData:
    """Variables over named dimensions with coordinates and attributes: the form of a result file.

    ``variables`` {name: Variable or (dims, values[, attrs])}; ``coords`` {dimension name: values (1-D:
    numbers or str)}; ``attrs`` {name: str or number} of the file.  Dimension lengths must agree between
    the variables and the coordinates (checked here, as xarray would)."""

    def __init__(self, variables: Mapping[str, Any], coords: Mapping[str, Any], attrs: Mapping[str, Any] | None = None):
        self.variables = {k: as_variable(v) for k, v in variables.items()}
        self.coords = {k: np.asarray(v) for k, v in coords.items()}
        self.attrs = dict(attrs or {})
        self.coord_attrs: dict[str, dict] = {k: {} for k in self.coords}
        sizes = {k: len(v) for k, v in self.coords.items()}
        for name, v in self.variables.items():
            if np.ndim(v.values) != len(v.dims):
                raise ValueError(f"variable {name!r}: {np.ndim(v.values)}-D values over dimensions {v.dims}")
            for d, n in zip(v.dims, np.shape(v.values)):
                if sizes.setdefault(d, n) != n:
                    raise ValueError(f"variable {name!r}: dimension {d!r} has length {n}, elsewhere {sizes[d]}")
        self.sizes = sizes

    def __setitem__(self, name: str, v) -> None:
        self.variables[name] = as_variable(v)

    def to_xarray(self):
        """The same content as an ``xarray.Dataset`` (imports xarray)."""
        import xarray as xr

        ds = xr.Dataset({k: (v.dims, v.values, dict(v.attrs)) for k, v in self.variables.items()},
                        coords=dict(self.coords), attrs=dict(self.attrs))
        for k, a in self.coord_attrs.items():
            ds[k].attrs.update(a)
        return ds


def _string_coord(values: np.ndarray) -> bool:
    return values.dtype.kind in "OUS"


def write_netcdf(path: str | Path, data: LabelledData, fill_value: float | None = None) -> None:
    """Write ``data`` to ``path`` as netCDF-4.  Floating-point variables may hold NaN only with a
    ``fill_value`` (stored in their place and declared as ``_FillValue``); infinite values, or NaN without a
    fill value, raise ``ValueError`` (a caller's bug: an output never carries a silent NaN)."""
    import h5netcdf
    import h5py

    for name, v in data.variables.items():
        if np.issubdtype(v.values.dtype, np.floating):
            if np.isinf(v.values).any():
                raise ValueError(f"variable '{name}' has infinite values; refusing to write them")
            if fill_value is None and np.isnan(v.values).any():
                raise ValueError(f"variable '{name}' has NaN values and no fill value was set")
    with h5netcdf.File(path, "w") as f:
        f.dimensions = dict(data.sizes)
        for dim in data.sizes:
            if dim not in data.coords:
                continue
            values = data.coords[dim]
            if _string_coord(values):
                var = f.create_variable(dim, (dim,), dtype=h5py.string_dtype("utf-8"))
                var[...] = np.asarray([str(x) for x in values], dtype=object)
            else:
                var = f.create_variable(dim, (dim,), data=values)
            var.attrs.update(data.coord_attrs.get(dim, {}))
        for name, v in data.variables.items():
            values = np.asarray(v.values)
            kw = {"compression": "gzip", "compression_opts": 4} if v.compress else {}
            if np.issubdtype(values.dtype, np.floating) and fill_value is not None:
                var = f.create_variable(name, v.dims, dtype=values.dtype, fillvalue=fill_value, **kw)
                var[...] = np.where(np.isnan(values), fill_value, values)
            else:
                var = f.create_variable(name, v.dims, data=values, **kw)
            var.attrs.update(dict(v.attrs))
        f.attrs.update(data.attrs)
